# replay, labeller and dashboard/stream server as separate services, with Redis for fan-out.
# Set QTM_LIVE_TOKEN before `docker compose up`: the stream server is reachable off-host.
services:
  replay:
    build: .
    command: ["qtm-live", "replay", "tests/data/synth_d02_front_crawl.c3d", "--host", "0.0.0.0", "--loop"]
    expose: ["22223"]

  redis:
    image: redis:7
    expose: ["6379"]

  labeller:
    build: .
    depends_on: [replay, redis]
    command: ["qtm-live", "run", "--qtm", "replay:22223", "--no-ws", "--quiet",
              "--redis", "redis://redis:6379", "--rt-out", "22224"]
    expose: ["22224"]

  server:
    build: .
    depends_on: [redis]
    command: ["qtm-live", "relay", "--redis", "redis://redis:6379",
              "--ws-host", "0.0.0.0", "--token", "${QTM_LIVE_TOKEN:?set QTM_LIVE_TOKEN}"]
    ports: ["8765:8765"]
