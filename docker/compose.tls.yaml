# The lab of compose.yaml over TLS: add this file after it.
#
#   docker/tls/make-certs.sh                        # a lab CA and certificates in docker/certs
#   docker compose -f docker/compose.yaml -f docker/compose.tls.yaml -p pendulab up -d
#
# zenoh: the router listens on tls/0.0.0.0:7447 only and asks every node and client for a
# certificate the lab's CA signed (mutual TLS); the user/password and the ACL of
# zenoh-router.json5 still apply on top. Each node joins it over tls/router:7447 with its
# own certificate, and listens on tls/127.0.0.1 itself.
# HTTPS: each node serves its API, WebSockets and dashboard over TLS with the same
# certificate (names rig-a / rig-b, localhost, 127.0.0.1): https://127.0.0.1:8081 with
# `curl --cacert docker/certs/ca.pem`. The rigs' device link (UDP on each rig's own
# internal network) is unchanged.
# PENDULAB_TLS_DIR moves the certificates (default docker/certs); for real certificates,
# put the university CA's (or Let's Encrypt's) files at the same names (docs/deployment.md).
x-tls-node: &tls-node
  # No curl or openssl in the image: the check is that the HTTPS port accepts; the lab's
  # tests (docker/tests/tls.py) check /healthz over TLS from the host.
  healthcheck:
    test: ["CMD", "bash", "-c", "exec 3<>/dev/tcp/127.0.0.1/8080"]
    interval: 3s

services:
  router:
    command:
      - -c
      - /etc/zenoh/zenoh-router.json5
      - --cfg=listen/endpoints:["tls/0.0.0.0:7447"]
      - --cfg=transport/link/tls/root_ca_certificate:"/etc/zenoh/tls/ca.pem"
      - --cfg=transport/link/tls/listen_certificate:"/etc/zenoh/tls/router/cert.pem"
      - --cfg=transport/link/tls/listen_private_key:"/etc/zenoh/tls/router/key.pem"
      - --cfg=transport/link/tls/enable_mtls:true
    volumes:
      - ${PENDULAB_TLS_DIR:-./certs}/ca.pem:/etc/zenoh/tls/ca.pem:ro
      - ${PENDULAB_TLS_DIR:-./certs}/router:/etc/zenoh/tls/router:ro

  rig-a:
    <<: *tls-node
    command:
      - --node=rig-a
      - --zenoh-config=/etc/pendulab/zenoh.json5
      - --zenoh-connect=tls/router:7447
      - --zenoh-listen=tls/127.0.0.1:7447
      - --zenoh-tls-ca=/etc/pendulab/tls/ca.pem
      - --zenoh-tls-cert=/etc/pendulab/tls/node/cert.pem
      - --zenoh-tls-key=/etc/pendulab/tls/node/key.pem
      - --tls-cert=/etc/pendulab/tls/node/cert.pem
      - --tls-key=/etc/pendulab/tls/node/key.pem
      - --public-url=https://${PENDULAB_PUBLIC_HOST:-127.0.0.1}:${PENDULAB_RIG_A_PORT:-8081}
    environment:
      PENDULAB_ALLOWED_ORIGINS: https://${PENDULAB_PUBLIC_HOST:-127.0.0.1}:${PENDULAB_RIG_B_PORT:-8082}
    volumes:
      - ${PENDULAB_TLS_DIR:-./certs}/ca.pem:/etc/pendulab/tls/ca.pem:ro
      - ${PENDULAB_TLS_DIR:-./certs}/rig-a:/etc/pendulab/tls/node:ro

  rig-b:
    <<: *tls-node
    command:
      - --node=rig-b
      - --zenoh-config=/etc/pendulab/zenoh.json5
      - --zenoh-connect=tls/router:7447
      - --zenoh-listen=tls/127.0.0.1:7447
      - --zenoh-tls-ca=/etc/pendulab/tls/ca.pem
      - --zenoh-tls-cert=/etc/pendulab/tls/node/cert.pem
      - --zenoh-tls-key=/etc/pendulab/tls/node/key.pem
      - --tls-cert=/etc/pendulab/tls/node/cert.pem
      - --tls-key=/etc/pendulab/tls/node/key.pem
      - --public-url=https://${PENDULAB_PUBLIC_HOST:-127.0.0.1}:${PENDULAB_RIG_B_PORT:-8082}
    environment:
      PENDULAB_ALLOWED_ORIGINS: https://${PENDULAB_PUBLIC_HOST:-127.0.0.1}:${PENDULAB_RIG_A_PORT:-8081}
    volumes:
      - ${PENDULAB_TLS_DIR:-./certs}/ca.pem:/etc/pendulab/tls/ca.pem:ro
      - ${PENDULAB_TLS_DIR:-./certs}/rig-b:/etc/pendulab/tls/node:ro
