# pendulab-server in a small image.
#
# Build from the repository root (the build context is the whole workspace):
#   docker build -f docker/Dockerfile -t pendulab-server .
# Run (HTTP on 8080, zenoh on 7447, data in a named volume):
#   docker run --rm -p 127.0.0.1:8080:8080 -v pendulab-data:/var/lib/pendulab pendulab-server --node rig-1
#
# Every option is also a PENDULAB_* variable; see `pendulab-server --help`.

# --- build -----------------------------------------------------------------
FROM rust:1-bookworm AS builder
WORKDIR /src
COPY . .
# The caches keep the registry and the target dir between builds (BuildKit).
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target \
    cargo build --release --locked -p pendulab-server --bin pendulab-server \
 && cp target/release/pendulab-server /usr/local/bin/pendulab-server

# --- run -------------------------------------------------------------------
FROM debian:bookworm-slim
RUN useradd --system --uid 10001 --user-group --home-dir /var/lib/pendulab --create-home \
        --shell /usr/sbin/nologin pendulab
COPY --from=builder /usr/local/bin/pendulab-server /usr/local/bin/pendulab-server
USER pendulab
WORKDIR /var/lib/pendulab
# Inside a container the server listens on every interface; publish the ports with care
# (the compose file binds them to the host's loopback).
ENV PENDULAB_LISTEN=0.0.0.0:8080 \
    PENDULAB_DATA_DIR=/var/lib/pendulab \
    PENDULAB_ZENOH_LISTEN=tcp/0.0.0.0:7447
VOLUME ["/var/lib/pendulab"]
EXPOSE 8080/tcp 7447/tcp
# No curl in the slim image: bash's /dev/tcp sends a plain HTTP/1.0 request to /healthz.
HEALTHCHECK --interval=10s --timeout=3s --start-period=10s --retries=3 \
    CMD ["bash", "-c", "exec 3<>/dev/tcp/127.0.0.1/8080 && printf 'GET /healthz HTTP/1.0\\r\\nHost: localhost\\r\\n\\r\\n' >&3 && head -n1 <&3 | grep -q ' 200 '"]
STOPSIGNAL SIGTERM
ENTRYPOINT ["pendulab-server"]
