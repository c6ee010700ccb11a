# A whole emulated mission of SCENARIO (default paper_keeping): a Zenoh router, the emulator
# (every PX4), one companion per vehicle (config/fleet/compose_$SCENARIO.toml), and mission
# control (obstacle tracks, the go, the recorder; summary.json, live.json and flight.mcap into
# OUT_DIR/$SCENARIO, default out/compose/). Host networking: the SITL ports 14540+i / 14580+i
# and the router's tcp/127.0.0.1:7447 are the fleet file's. One image, built by `make image`.
#
#   make image && docker-compose -f docker/compose.yaml up      (or `docker compose`)
#   SCENARIO=short_keeping docker-compose -f docker/compose.yaml up
#   companion monitor --config config/fleet/compose_paper_keeping.toml     (watch it)
#   docker-compose -f docker/compose.yaml --profile watch up   (also the monitor's page, :8080)
#   docker-compose -f docker/compose.yaml down
#
# `down` stops in reverse dependency order: the companions first (SIGTERM: offboard stop, PX4
# holds, exit 0), then the emulator, mission control and the router. `mission` exits when the
# flight is judged (0: no collision and every vehicle arrived); the vehicles keep holding at
# their targets until `down`.
x-fleet: &fleet
  image: ${FC_IMAGE:-formation-companion:local}
  pull_policy: never      # built here (router's build:), never in a registry
  network_mode: host
  init: true              # tini as PID 1: forwards SIGTERM, reaps, passes the exit code on
  stop_grace_period: 15s
  volumes:
    - ../config:/app/config:ro    # edit a scenario or fleet file without rebuilding

x-companion: &companion
  <<: *fleet
  restart: on-failure:3   # a crashed daemon rejoins (it skips the takeoff when in the air)
  depends_on: [router, emulator]

services:
  router:
    <<: *fleet
    # the only service with build: every service runs this one image
    build:
      context: ..
      dockerfile: docker/Dockerfile
      network: host
      args: {BASE: "${BASE:-python:3.11-slim}"}   # e.g. BASE=formation-companion/base:bookworm
    restart: on-failure:3
    command: ["fleet-sim", "router", "--listen", "tcp/127.0.0.1:7447"]

  emulator:
    <<: *fleet
    restart: on-failure:3
    depends_on: [router]    # so the router's build comes first; stopped after the companions
    command: ["fleet-sim", "vehicles", "--scenario", "config/scenarios/${SCENARIO:-paper_keeping}.toml",
              "--no-gcs", "--log-level", "WARNING"]

  companion-0:
    <<: *companion
    command: ["companion", "run", "--config", "config/fleet/compose_${SCENARIO:-paper_keeping}.toml", "--vehicle", "0"]
  companion-1:
    <<: *companion
    command: ["companion", "run", "--config", "config/fleet/compose_${SCENARIO:-paper_keeping}.toml", "--vehicle", "1"]
  companion-2:
    <<: *companion
    command: ["companion", "run", "--config", "config/fleet/compose_${SCENARIO:-paper_keeping}.toml", "--vehicle", "2"]
  companion-3:
    <<: *companion
    command: ["companion", "run", "--config", "config/fleet/compose_${SCENARIO:-paper_keeping}.toml", "--vehicle", "3"]
  companion-4:
    <<: *companion
    command: ["companion", "run", "--config", "config/fleet/compose_${SCENARIO:-paper_keeping}.toml", "--vehicle", "4"]

  mission:
    <<: *fleet
    depends_on: [router]
    volumes:
      - ../config:/app/config:ro
      - ${OUT_DIR:-../out/compose}:/out
    command: ["fleet-sim", "mission", "config/scenarios/${SCENARIO:-paper_keeping}.toml",
              "--connect", "tcp/127.0.0.1:7447", "--listen", "tcp/127.0.0.1:0",
              "--fleet", "${SCENARIO:-paper_keeping}",
              "--out", "/out/${SCENARIO:-paper_keeping}", "--show"]

  monitor:   # only with --profile watch: the monitor's live page on http://127.0.0.1:8080
    <<: *fleet
    profiles: [watch]
    depends_on: [router]
    command: ["companion", "monitor", "--config", "config/fleet/compose_${SCENARIO:-paper_keeping}.toml",
              "--no-table", "--web", "127.0.0.1:8080"]
