# pendulab-server, and the device emulator, in small images made from binaries built on
# the host: no toolchain is fetched here, so a machine without a registry (or without the
# network) builds them too. docker/build-images.sh prepares the build context (bin/ with
# the binaries of one cargo profile) and calls this file; see docs/deployment.md.
#
#   docker/build-images.sh                               # release, FROM debian:bookworm-slim
#   docker/build-images.sh --profile debug --base pendulab-base:bookworm   # as CI does
#
# The binaries link against the host's glibc: build them on Debian bookworm (glibc 2.36)
# or older, the base image's release. Stages: `server` (the default) and `emulator`.
# Written for the classic builder too (no BuildKit syntax): docker without buildx has
# only that one.

ARG BASE_IMAGE=debian:bookworm-slim

FROM ${BASE_IMAGE} AS runtime
# One unprivileged user for both images. It owns the data directory, so a new named
# volume mounted there starts out its own (docker copies the image's directory into an
# empty volume, ownership included).
RUN useradd --system --uid 10001 --user-group --home-dir /var/lib/pendulab --no-create-home \
        --shell /usr/sbin/nologin pendulab \
 && install -d -o pendulab -g pendulab -m 0750 /var/lib/pendulab

# --- a rig's emulator ------------------------------------------------------------------
FROM runtime AS emulator
COPY bin/pendulab /usr/local/bin/pendulab
USER pendulab
EXPOSE 9000/udp
ENTRYPOINT ["pendulab", "emulate-device"]
# Every interface of the container: the rig's host reaches it over the rig's own network.
CMD ["--udp", "0.0.0.0:9000"]

# --- the lab server (the default target) -------------------------------------------------
FROM runtime AS server
COPY bin/pendulab-server /usr/local/bin/pendulab-server
USER pendulab
WORKDIR /var/lib/pendulab
# Inside a container the server listens on every interface; publish the ports with care
# (the compose file binds them to the host's loopback).
ENV PENDULAB_LISTEN=0.0.0.0:8080 \
    PENDULAB_DATA_DIR=/var/lib/pendulab \
    PENDULAB_ZENOH_LISTEN=tcp/0.0.0.0:7447
VOLUME ["/var/lib/pendulab"]
EXPOSE 8080/tcp 7447/tcp
# No curl in the base image: bash's /dev/tcp sends a plain HTTP/1.0 request to /healthz.
HEALTHCHECK --interval=10s --timeout=3s --start-period=10s --retries=3 \
    CMD ["bash", "-c", "exec 3<>/dev/tcp/127.0.0.1/8080 && printf 'GET /healthz HTTP/1.0\\r\\nHost: localhost\\r\\n\\r\\n' >&3 && head -n1 <&3 | grep -q ' 200 '"]
STOPSIGNAL SIGTERM
ENTRYPOINT ["pendulab-server"]
