# A two-rig lab on one machine: a zenoh router and two pendulab nodes connected to it.
#
#   docker compose -f docker/compose.yaml up --build
#
# HTTP: rig-a on http://127.0.0.1:8081, rig-b on http://127.0.0.1:8082.
# zenoh: the router on tcp/127.0.0.1:7447; a dashboard connected there sees pendulab/**.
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
  depends_on:
    - router

services:
  router:
    image: eclipse/zenoh:1.10.2
    init: true
    restart: unless-stopped
    # zenohd: listen for the nodes and dashboards; no multicast scouting (Docker
    # networks do not carry it, and the nodes connect explicitly).
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports:
      - "127.0.0.1:7447:7447"

  rig-a:
    <<: *pendulab
    command:
      - --node=rig-a
      - --listen=0.0.0.0:8080
      - --zenoh-connect=tcp/router:7447
    ports:
      - "127.0.0.1:8081:8080"
    volumes:
      - rig-a-data:/var/lib/pendulab

  rig-b:
    <<: *pendulab
    command:
      - --node=rig-b
      - --listen=0.0.0.0:8080
      - --zenoh-connect=tcp/router:7447
    ports:
      - "127.0.0.1:8082:8080"
    volumes:
      - rig-b-data:/var/lib/pendulab

volumes:
  rig-a-data:
  rig-b-data:
