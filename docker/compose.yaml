# A 5-vehicle fleet of config/fleet/compose_keeping.toml: one emulator (all PX4s) and one
# companion per vehicle, on the host network so MAVLink ports 14540+i / 14580+i and Zenoh
# tcp/127.0.0.1:7447 (companion-0 listens, the others connect: a peer mesh, no router) match
# the fleet file. No obstacles and no mission go here (wait_for_go = false): obstacle tracks
# and the go come from `fleet-sim run`, which runs the whole flight without docker.
#   docker compose -f docker/compose.yaml up      (down: SIGTERM -> offboard stop -> Hold)
x-fleet: &fleet
  build: {context: .., dockerfile: docker/Dockerfile}
  network_mode: host
  init: true            # forwards SIGTERM so companions stop offboard (PX4 -> Hold) on `down`
  stop_grace_period: 10s

services:
  emulator:
    <<: *fleet
    command: ["python", "-m", "sim.emulator", "--scenario", "config/scenarios/paper_keeping.toml",
              "--no-gcs"]
  companion-0: {<<: *fleet, depends_on: [emulator], command: ["companion", "run", "--config", "config/fleet/compose_keeping.toml", "--vehicle", "0"]}
  companion-1: {<<: *fleet, depends_on: [emulator], command: ["companion", "run", "--config", "config/fleet/compose_keeping.toml", "--vehicle", "1"]}
  companion-2: {<<: *fleet, depends_on: [emulator], command: ["companion", "run", "--config", "config/fleet/compose_keeping.toml", "--vehicle", "2"]}
  companion-3: {<<: *fleet, depends_on: [emulator], command: ["companion", "run", "--config", "config/fleet/compose_keeping.toml", "--vehicle", "3"]}
  companion-4: {<<: *fleet, depends_on: [emulator], command: ["companion", "run", "--config", "config/fleet/compose_keeping.toml", "--vehicle", "4"]}
