# The one description of the stack. Docker Compose runs it in containers; `flightstack up`
# (and `make sitl`, and the integration tests) run the same services, commands and environment
# as local processes. `x-local` says what differs locally (see services/cli/up.py):
#   - no Zenoh router: local services form a peer-to-peer mesh on loopback;
#   - the Zenoh variables below are removed, so the built-in default (peer, loopback mesh) applies.
# ${VAR:-default} is interpolated by Docker Compose (from the shell) and by the launcher (from its
# environment): FLIGHTSTACK_INSTANCE (PX4 SITL instance i: autopilot 14580+i -> 14540+i) with
# FLIGHTSTACK_MAVLINK_API_PORT (14540+i), FLIGHTSTACK_SEED, FLIGHTSTACK_FLIGHT_DIR.
#
# In containers (README, "Docker Compose"; the subset of the Compose file format that Compose v2
# and Debian's docker-compose 1.29 both run: no top-level name, no build secrets):
#     make image                                              # the image, from a local wheelhouse
#     flightstack credentials ./credentials --uid 10001       # each container's own folder, for its user (vehicle 1)
#     install -d -o 10001 -g 10001 flights                    # where the recorder writes
#     docker compose up --exit-code-from controller           # flies the sim's mission, then stops
#     docker compose run --rm report                          # judges flights/latest on the sim's truth
#     docker compose down
# Real PX4 SITL (SIH) instead of the sim, from a PX4 SITL build of yours: compose.px4.yaml.
#
# MAVLink: the autopilot (sim or PX4) and the bridge share one network namespace (the `vehicle`
# container's: network_mode: service:vehicle), so the PX4 SITL API link is on 127.0.0.1 exactly as
# on one machine: the autopilot binds 14580 and sends to 14540, the bridge listens on 14540.
#
# Security: every service authenticates with its own certificate (mutual TLS) and the router
# enforces the access-control policy of services/runtime/security.py. Each container mounts its
# identity's folder alone (ca.pem, its .pem and .key; ca.key stays on the host) and runs as
# FLIGHTSTACK_UID:FLIGHTSTACK_GID (default 10001, the image's user), which must be able to read it.
# The router is `flightstack router` (the services' own eclipse-zenoh, as a router, with that
# policy). Local runs take FLIGHTSTACK_CREDENTIALS from the environment (`flightstack sitl` makes
# fresh ones per flight); without it they run an open mesh and say so.

x-zenoh-client: &zenoh-client
  FLIGHTSTACK_ZENOH_MODE: client
  FLIGHTSTACK_ZENOH_CONNECT: tcp/zenoh:7447  # tls/ with credentials (services/runtime/security.py)
  FLIGHTSTACK_ZENOH_LISTEN: none
  FLIGHTSTACK_VEHICLE: "${FLIGHTSTACK_VEHICLE:-1}"  # its services' identities name it: credentials DIR/<service>.<vehicle>
  FLIGHTSTACK_CREDENTIALS: /credentials

# The control loop's services (bridge, estimator, controller) run at SCHED_FIFO priority
# FLIGHTSTACK_LOOP_RT_PRIORITY (1..99, default 10; 0: the normal scheduler): on a loaded machine a
# woken loop thread runs at once, not after the sim, the recorder or anything else (measured with
# bench/bench_loop.py: p50 -30 %, p99 -45 %). Without CAP_SYS_NICE a service says so and runs at
# normal priority; the kernel's RT throttling leaves the rest of the machine 5 % whatever happens.
# In a container the service's user is not root, so CAP_SYS_NICE alone does not allow it: an rtprio
# limit would (ulimits: {rtprio: 10}), where the engine may raise one (this repository's CI engine may
# not: "error setting rlimits"), so it is left to the deployment; the services say they run without.
x-loop-priority: &loop-priority
  FLIGHTSTACK_RT_PRIORITY: "${FLIGHTSTACK_LOOP_RT_PRIORITY:-10}"

x-local-mesh: &local-mesh
  environment:
    FLIGHTSTACK_ZENOH_MODE: null
    FLIGHTSTACK_ZENOH_CONNECT: null
    FLIGHTSTACK_ZENOH_LISTEN: null
    FLIGHTSTACK_CREDENTIALS: "${FLIGHTSTACK_CREDENTIALS:-}"  # the caller's, or none (open mesh)

x-service: &service
  image: flightstack:latest
  build:
    context: .
    args:
      BASE_IMAGE: "${FLIGHTSTACK_BASE_IMAGE:-python:3.11-slim-bookworm}"
  user: "${FLIGHTSTACK_UID:-10001}:${FLIGHTSTACK_GID:-10001}"
  restart: "no"
  stop_signal: SIGTERM
  stop_grace_period: 15s

services:
  zenoh:
    <<: *service
    command: ["flightstack", "router", "--credentials", "/credentials", "--listen", "tcp/0.0.0.0:7447"]
    networks: [flightstack]
    # the operator's tools on this host reach the mesh here (FLIGHTSTACK_ROUTER_PORT when 7447 is taken)
    ports: ["127.0.0.1:${FLIGHTSTACK_ROUTER_PORT:-7447}:7447"]
    volumes: ["${FLIGHTSTACK_CREDENTIALS_DIR:-./credentials}/router:/credentials:ro"]
    x-local:
      skip: true

  # The vehicle's network namespace: the autopilot (sim or PX4) and the bridge share its loopback,
  # as on the vehicle's own computer. It holds the namespace and nothing else, so a service that
  # dies at start leaves the others theirs to start and say why (a namespace owned by the bridge
  # would take the autopilot down with it, and Compose would hide both services' last lines).
  vehicle:
    <<: *service
    # PID 1 ignores a signal it has no handler for: block them and wait for one (exit 0 on stop)
    command: ["python3", "-c", "import signal as s; t = {s.SIGTERM, s.SIGINT}; s.pthread_sigmask(s.SIG_BLOCK, t); s.sigwait(t)"]
    networks: [flightstack]
    x-local:
      skip: true

  px4_bridge:
    <<: *service
    network_mode: "service:vehicle"
    # FLIGHTSTACK_PX4_UORB (a locator, e.g. tcp/127.0.0.1:7456): PX4 over its Zenoh module (uORB)
    # instead of MAVLink, the bridge the router PX4 connects to (flightstack sitl --profile px4-uorb)
    command: ["flightstack", "px4_bridge", "--mavlink", "udpin:127.0.0.1:${FLIGHTSTACK_MAVLINK_API_PORT:-14540}",
              "--uorb", "${FLIGHTSTACK_PX4_UORB:-}"]
    cap_add: [SYS_NICE]  # for FLIGHTSTACK_LOOP_RT_PRIORITY
    environment:
      <<: [*zenoh-client, *loop-priority]
    volumes: ["${FLIGHTSTACK_CREDENTIALS_DIR:-./credentials}/px4_bridge.${FLIGHTSTACK_VEHICLE:-1}:/credentials:ro"]
    depends_on: [zenoh, vehicle]
    healthcheck: &alive-check
      test: ["CMD", "flightstack", "status", "--wait-alive", "px4_bridge", "--timeout", "5"]
      interval: 10s
      timeout: 8s
      retries: 3
      start_period: 5s
    x-local: *local-mesh

  sim:
    <<: *service
    # Compose runs the sim by default (compose.px4.yaml puts real PX4 in its place); locally it is
    # the sim profile (flightstack sitl --profile px4 starts PX4 itself)
    command: ["flightstack", "sim", "--instance", "${FLIGHTSTACK_INSTANCE:-0}", "--seed", "${FLIGHTSTACK_SEED:-1}"]
    environment:
      <<: *zenoh-client
    volumes: ["${FLIGHTSTACK_CREDENTIALS_DIR:-./credentials}/sim.${FLIGHTSTACK_VEHICLE:-1}:/credentials:ro"]
    network_mode: "service:vehicle"
    depends_on: [vehicle, px4_bridge]
    healthcheck:
      <<: *alive-check
      test: ["CMD", "flightstack", "status", "--wait-alive", "sim", "--timeout", "5"]
    x-local:
      <<: *local-mesh
      profiles: [sim]

  estimator:
    <<: *service
    networks: [flightstack]
    command: ["flightstack", "estimator", "--model", "default"]
    cap_add: [SYS_NICE]  # for FLIGHTSTACK_LOOP_RT_PRIORITY
    environment:
      <<: [*zenoh-client, *loop-priority]
    volumes: ["${FLIGHTSTACK_CREDENTIALS_DIR:-./credentials}/estimator.${FLIGHTSTACK_VEHICLE:-1}:/credentials:ro"]
    depends_on: [px4_bridge]
    healthcheck:
      <<: *alive-check
      test: ["CMD", "flightstack", "status", "--wait-alive", "estimator", "--timeout", "5"]
    x-local: *local-mesh

  controller:
    <<: *service
    networks: [flightstack]
    command: ["flightstack", "controller", "--mission", "services/controller/missions/sitl.yaml"]
    cap_add: [SYS_NICE]  # for FLIGHTSTACK_LOOP_RT_PRIORITY
    environment:
      <<: [*zenoh-client, *loop-priority]
    volumes: ["${FLIGHTSTACK_CREDENTIALS_DIR:-./credentials}/controller.${FLIGHTSTACK_VEHICLE:-1}:/credentials:ro"]
    depends_on: [px4_bridge, estimator]
    healthcheck:
      <<: *alive-check
      test: ["CMD", "flightstack", "status", "--wait-alive", "controller", "--timeout", "5"]
    x-local: *local-mesh

  recorder:
    <<: *service
    networks: [flightstack]
    command: ["flightstack", "recorder", "--output", "${FLIGHTSTACK_FLIGHT_DIR:-flights/latest}/recording.mcap"]
    environment:
      <<: *zenoh-client
    # the flights folder must be writable by FLIGHTSTACK_UID (a missing one Docker makes root's)
    volumes: ["${FLIGHTSTACK_FLIGHTS_DIR:-./flights}:/app/flights",
              "${FLIGHTSTACK_CREDENTIALS_DIR:-./credentials}/recorder.${FLIGHTSTACK_VEHICLE:-1}:/credentials:ro"]
    depends_on: [zenoh]
    healthcheck:
      <<: *alive-check
      test: ["CMD", "flightstack", "status", "--wait-alive", "recorder", "--timeout", "5"]
    x-local:
      <<: *local-mesh
      observer: true  # starts first and stops last: it records everything the others publish

  # `docker compose run --rm report`: summary.json and flight.png of the last flight, judged on the
  # sim's ground truth (PX4 SIH's on real PX4), and its summary printed; exit 0 only if it passed
  report:
    <<: *service
    profiles: [tools]
    command: ["flightstack", "report", "${FLIGHTSTACK_FLIGHT_DIR:-flights/latest}"]
    network_mode: none
    volumes: ["${FLIGHTSTACK_FLIGHTS_DIR:-./flights}:/app/flights"]
    x-local:
      skip: true

# Profiles locally (flightstack up / sitl --profile): sim (default), or px4, real PX4 SITL in the
# sim's place (started by flightstack sitl, or yours)
x-local-profiles: [sim, px4]

networks:
  flightstack: {}
