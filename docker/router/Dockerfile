# The lab's zenoh router: zenohd built on the host from crates.io
# (docker/router/build-zenohd.sh), FROM the same base as the server's image, so with
# pendulab-base:bookworm no registry is needed. docker/build-images.sh prepares the
# context (the binary alone) and calls this file.
# The configuration comes from outside: compose mounts docker/zenoh-router.json5 and its
# users file in /etc/zenoh.

ARG BASE_IMAGE=debian:bookworm-slim
FROM ${BASE_IMAGE}
RUN useradd --system --uid 10002 --user-group --no-create-home --shell /usr/sbin/nologin zenoh
COPY zenohd /usr/local/bin/zenohd
USER zenoh
# Plain log lines: zenohd colours them even when they go to a file, as docker's logs are.
ENV NO_COLOR=1
EXPOSE 7447/tcp
# Up once its TCP listener accepts (no HTTP in the router: its REST plugin stays off).
HEALTHCHECK --interval=10s --timeout=3s --start-period=5s --retries=3 \
    CMD ["bash", "-c", "exec 3<>/dev/tcp/127.0.0.1/7447"]
STOPSIGNAL SIGTERM
ENTRYPOINT ["zenohd"]
CMD ["-c", "/etc/zenoh/zenoh-router.json5"]
