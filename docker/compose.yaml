# A two-rig lab on one machine: a zenoh router, two pendulab nodes connected to it, and
# each node's rig, here an emulator (`pendulab emulate-device`) speaking the device link
# over UDP. Build the images first (no registry needed; docs/deployment.md):
#
#   docker/build-images.sh --base pendulab-base:bookworm
#   docker compose -f docker/compose.yaml -p pendulab up -d     # or docker-compose
#
# HTTP: rig-a on http://127.0.0.1:8081, rig-b on http://127.0.0.1:8082; each node's admin
# token is in its volume (`docker compose … exec rig-a cat admin.token`). A rig is
# registered once, and comes back with the node's store: POST /api/v1/devices
# {"url": "udp://rig-a-emu:9000"} on rig-a (rig-b-emu on rig-b).
# zenoh: the router on tcp/127.0.0.1:7447, with user/password and access control
# (zenoh-router.json5, users in zenoh-users.txt): a client joins with a user, e.g.
# zenoh-viewer.json5 (sees pendulab/**, its puts are dropped) or zenoh-operator.json5
# (may put on …/cmd/**). Replace every password of zenoh-users.txt and of the
# zenoh-rig-*.json5 / client files before the lab leaves one machine.
# Ports are published on the host's loopback only; PENDULAB_PUBLISH_ADDR and the
# PENDULAB_*_PORT variables below move them, PENDULAB_PUBLIC_HOST names the host in the
# URL each node advertises to the other's dashboard (its Sites view), and each node admits
# commands from the other's dashboard (PENDULAB_ALLOWED_ORIGINS), checked with its own tokens.
#
# Networks: `lab` carries zenoh between the nodes and the router; each rig has its own
# network to its node, as a rig's cable would, so a cut of the lab network leaves every
# control loop with its rig.

# Both nodes run one image, and both emulators another (docker/build-images.sh).
x-node: &node
  image: ${PENDULAB_SERVER_IMAGE:-pendulab-server:latest}
  init: true
  restart: unless-stopped
  # real time: SCHED_FIFO for the shard threads and locked memory (the server asks for
  # both at start and warns once, naming what was refused; /healthz → rt says what it got).
  # An engine that runs under lower limits itself cannot raise a container's (runc:
  # "error setting rlimit type 14"): set PENDULAB_RTPRIO=0 and PENDULAB_MEMLOCK to its
  # limit in bytes there, and the nodes run under normal scheduling.
  cap_add:
    - SYS_NICE
    - IPC_LOCK
  ulimits:
    rtprio: ${PENDULAB_RTPRIO:-99}
    memlock: ${PENDULAB_MEMLOCK:--1}
  # The image's check, more often than its 10 s: docker runs the first one only an
  # interval after the start, and a restarted node should show healthy in seconds.
  healthcheck:
    interval: 3s
  depends_on:
    router:
      condition: service_healthy

x-emulator: &emulator
  image: ${PENDULAB_EMULATOR_IMAGE:-pendulab-emulator:latest}
  init: true
  restart: unless-stopped

services:
  router:
    image: ${PENDULAB_ROUTER_IMAGE:-pendulab-zenohd:1.10.2}
    init: true
    restart: unless-stopped
    # zenohd from the lab's file: listen on 7447, no scouting, user/password, the ACL.
    # (zenohd starts its REST plugin only with --rest-http-port; keep it off: its HTTP
    # puts would come from inside the router, where no ACL subject applies.)
    command: ["-c", "/etc/zenoh/zenoh-router.json5"]
    volumes:
      - ./zenoh-router.json5:/etc/zenoh/zenoh-router.json5:ro
      - ./zenoh-users.txt:/etc/zenoh/zenoh-users.txt:ro
    ports:
      - "${PENDULAB_PUBLISH_ADDR:-127.0.0.1}:${PENDULAB_ROUTER_PORT:-7447}:7447"
    # The nodes wait for it (depends_on: healthy): check it often at start.
    healthcheck:
      interval: 2s
    networks: [lab]

  rig-a:
    <<: *node
    command:
      - --node=rig-a
      - --zenoh-config=/etc/pendulab/zenoh.json5
      - --zenoh-connect=tcp/router:7447
      # only through the router (the image listens on 0.0.0.0): its ACL is the gate
      - --zenoh-listen=tcp/127.0.0.1:7447
    ports:
      - "${PENDULAB_PUBLISH_ADDR:-127.0.0.1}:${PENDULAB_RIG_A_PORT:-8081}:8080"
    # Where other nodes' dashboards link to this one (GET /api/v1/sites), and the other
    # node's dashboard, which may send commands here with a token of this node.
    environment:
      PENDULAB_PUBLIC_URL: http://${PENDULAB_PUBLIC_HOST:-127.0.0.1}:${PENDULAB_RIG_A_PORT:-8081}
      PENDULAB_ALLOWED_ORIGINS: http://${PENDULAB_PUBLIC_HOST:-127.0.0.1}:${PENDULAB_RIG_B_PORT:-8082}
    volumes:
      - rig-a-data:/var/lib/pendulab
      - ./zenoh-rig-a.json5:/etc/pendulab/zenoh.json5:ro
    networks: [lab, rig-a-link]

  rig-b:
    <<: *node
    command:
      - --node=rig-b
      - --zenoh-config=/etc/pendulab/zenoh.json5
      - --zenoh-connect=tcp/router:7447
      # only through the router (the image listens on 0.0.0.0): its ACL is the gate
      - --zenoh-listen=tcp/127.0.0.1:7447
    ports:
      - "${PENDULAB_PUBLISH_ADDR:-127.0.0.1}:${PENDULAB_RIG_B_PORT:-8082}:8080"
    # Where other nodes' dashboards link to this one (GET /api/v1/sites), and the other
    # node's dashboard, which may send commands here with a token of this node.
    environment:
      PENDULAB_PUBLIC_URL: http://${PENDULAB_PUBLIC_HOST:-127.0.0.1}:${PENDULAB_RIG_B_PORT:-8082}
      PENDULAB_ALLOWED_ORIGINS: http://${PENDULAB_PUBLIC_HOST:-127.0.0.1}:${PENDULAB_RIG_A_PORT:-8081}
    volumes:
      - rig-b-data:/var/lib/pendulab
      - ./zenoh-rig-b.json5:/etc/pendulab/zenoh.json5:ro
    networks: [lab, rig-b-link]

  rig-a-emu:
    <<: *emulator
    command: ["--udp", "0.0.0.0:9000", "--preset", "table1"]
    networks: [rig-a-link]

  rig-b-emu:
    <<: *emulator
    command: ["--udp", "0.0.0.0:9000", "--preset", "table1"]
    networks: [rig-b-link]

networks:
  lab:
  # internal: a rig talks to its node and nothing else, not even the host's outside.
  rig-a-link:
    internal: true
  rig-b-link:
    internal: true

volumes:
  rig-a-data:
  rig-b-data:
