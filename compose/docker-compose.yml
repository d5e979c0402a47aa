# MSTT topology: one zenoh router, one planner-server, N sim-clients, one recorder.
#
#   docker compose -f compose/docker-compose.yml up --build --scale sim-client=4
#
# Docker does not run on the project's machines: compose/launch_local.py runs this same file as
# plain processes (an in-process zenoh router on 127.0.0.1), and tests/test_compose.py checks that
# every command below exists in our CLIs (the launcher reads this file with PyYAML).
# Two hosts, two linked routers, two planner replicas: compose/docker-compose.two-hosts.yml.
# Variants: config/router-tls.json5 + config/client-tls.json5 (TLS, certificates from
# compose/make_certs.sh), config/router-acl.json5 + config/*-acl.json5 (logins and access control).
name: "mstt"

services:
  router:
    image: "eclipse/zenoh:1.10.2"
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - "./config/router.json5:/etc/zenoh/router.json5:ro"
    ports:
      - "127.0.0.1:7447:7447"
    restart: "unless-stopped"

  planner:
    image: "mstt:latest"
    build:
      context: ".."
      dockerfile: "compose/Dockerfile"
    command: ["planner-server", "--config", "/etc/mstt/server.json5"]
    volumes:
      - "./config:/etc/mstt:ro"
    depends_on:
      - "router"
    restart: "unless-stopped"

  sim-client:
    image: "mstt:latest"
    command: ["sim-client", "eval", "--env", "maze2d", "--episodes", "10", "--connect", "tcp/router:7447", "--wait", "60", "--json", "/data/eval/{run}.json", "--merge-into", "/data/eval/merged.json", "--png-dir", "/data/eval/png/{run}", "--quiet"]
    volumes:
      - "eval:/data/eval"
    depends_on:
      - "planner"
      - "recorder"
    deploy:
      replicas: 2

  recorder:
    image: "mstt:latest"
    command: ["sim-client", "record", "--out", "/data/records", "--config", "/etc/mstt/client.json5"]
    volumes:
      - "./config:/etc/mstt:ro"
      - "records:/data/records"
    depends_on:
      - "router"
    restart: "unless-stopped"

volumes:
  eval: {}
  records: {}
