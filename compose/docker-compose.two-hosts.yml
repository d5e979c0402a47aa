# MSTT on two hosts: each host runs a zenoh router, the routers are linked; host 1 runs two planner
# replicas, host 2 the sim clients and the recorder. Multicast is off, leases are short (3 s).
#
#   docker compose -f compose/docker-compose.two-hosts.yml up --build --scale sim-client=4
#   python compose/launch_local.py --compose compose/docker-compose.two-hosts.yml    # as local processes
#
# On real hosts, run the "host1" services on one machine and the "host2" services on the other and
# replace router-a in config/router-b.json5 (and the --connect flags) with host 1's address.
# Clients spread their plan requests over the replicas (sim_client/planner_client.py); see
# docs/deploy.md.
name: "mstt-two-hosts"

x-mstt: &mstt
  image: "mstt:latest"
  build:
    context: ".."
    dockerfile: "compose/Dockerfile"

services:
  router-a:                                  # host 1
    image: "eclipse/zenoh:1.10.2"
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - "./config/router-a.json5:/etc/zenoh/router.json5:ro"
    ports:
      - "127.0.0.1:7447:7447"
    restart: "unless-stopped"

  router-b:                                  # host 2, linked to host 1
    image: "eclipse/zenoh:1.10.2"
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - "./config/router-b.json5:/etc/zenoh/router.json5:ro"
    ports:
      - "127.0.0.1:7448:7447"
    depends_on:
      - "router-a"
    restart: "unless-stopped"

  planner:                                   # host 1: two replicas of the planner
    <<: *mstt
    command: ["planner-server", "--connect", "tcp/router-a:7447", "--metrics-port", "9464", "--metrics-addr", "0.0.0.0"]
    depends_on:
      - "router-a"
    deploy:
      replicas: 2
    restart: "unless-stopped"

  recorder:                                  # host 2
    <<: *mstt
    command: ["sim-client", "record", "--out", "/data/records", "--connect", "tcp/router-b:7447"]
    volumes:
      - "records:/data/records"
    depends_on:
      - "router-b"
    restart: "unless-stopped"

  sim-client:                                # host 2
    <<: *mstt
    command: ["sim-client", "eval", "--env", "maze2d", "--episodes", "10", "--connect", "tcp/router-b:7447", "--wait", "60", "--json", "/data/eval/{run}.json", "--merge-into", "/data/eval/merged.json", "--png-dir", "/data/eval/png/{run}", "--quiet"]
    volumes:
      - "eval:/data/eval"
    depends_on:
      - "router-b"
      - "planner"
      - "recorder"
    deploy:
      replicas: 2

volumes:
  eval: {}
  records: {}
