# A two-rig lab on one machine: a zenoh router and two pendulab nodes connected to it.
#
#   docker compose -f docker/compose.yaml up --build
#
# HTTP: rig-a on http://127.0.0.1:8081, rig-b on http://127.0.0.1:8082.
# zenoh: the router on tcp/127.0.0.1:7447, with user/password and access control
# (zenoh-router.json5, users in zenoh-users.txt): a client joins with a user, e.g.
# zenoh-viewer.json5 (sees pendulab/**, its puts are dropped) or zenoh-operator.json5
# (may put on …/cmd/**). Replace every password of zenoh-users.txt and of the
# zenoh-rig-*.json5 / client files before the lab leaves one machine.
# Ports are published on the host's loopback only; change the bindings to open the lab
# to a network.
name: pendulab

# Both nodes run the same image, built once from the workspace.
x-pendulab: &pendulab
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: pendulab-server:latest
  init: true
  restart: unless-stopped
  # real time: SCHED_FIFO for the shard threads and locked memory (the server asks for
  # both at start and warns once, naming what was refused; /healthz → rt says what it got).
  cap_add:
    - SYS_NICE
    - IPC_LOCK
  ulimits:
    rtprio: 99
    memlock: -1
  depends_on:
    - router

services:
  router:
    image: eclipse/zenoh:1.10.2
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
      - "127.0.0.1:7447:7447"

  rig-a:
    <<: *pendulab
    command:
      - --node=rig-a
      - --listen=0.0.0.0:8080
      - --zenoh-config=/etc/pendulab/zenoh.json5
      - --zenoh-connect=tcp/router:7447
      # only through the router (the image listens on 0.0.0.0): its ACL is the gate
      - --zenoh-listen=tcp/127.0.0.1:7447
    ports:
      - "127.0.0.1:8081:8080"
    volumes:
      - rig-a-data:/var/lib/pendulab
      - ./zenoh-rig-a.json5:/etc/pendulab/zenoh.json5:ro

  rig-b:
    <<: *pendulab
    command:
      - --node=rig-b
      - --listen=0.0.0.0:8080
      - --zenoh-config=/etc/pendulab/zenoh.json5
      - --zenoh-connect=tcp/router:7447
      # only through the router (the image listens on 0.0.0.0): its ACL is the gate
      - --zenoh-listen=tcp/127.0.0.1:7447
    ports:
      - "127.0.0.1:8082:8080"
    volumes:
      - rig-b-data:/var/lib/pendulab
      - ./zenoh-rig-b.json5:/etc/pendulab/zenoh.json5:ro

volumes:
  rig-a-data:
  rig-b-data:
