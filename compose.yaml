# The one description of the stack. Docker Compose runs it in containers; `flightstack up`
# (and `make sitl`, and the integration tests) run the same services, commands and environment
# as local processes. `x-local` says what differs locally (see services/cli/up.py):
#   - no Zenoh router: local services form a peer-to-peer mesh on loopback;
#   - the Zenoh variables below are removed, so the built-in default (peer, loopback mesh) applies.
# ${VAR:-default} is interpolated by Docker Compose (from the shell) and by the launcher (from its
# environment): FLIGHTSTACK_INSTANCE (PX4 SITL instance i: autopilot 14580+i -> 14540+i) with
# FLIGHTSTACK_MAVLINK_API_PORT (14540+i), FLIGHTSTACK_SEED, FLIGHTSTACK_FLIGHT_DIR.
#
# Profiles: `sim` (default) flies the project's SITL plant; `px4` flies real PX4 SITL (SIH
# quadrotor) in place of the sim:  docker compose --profile px4 up
#
# MAVLink: the autopilot (sim or PX4) shares the bridge's network namespace
# (network_mode: service:px4_bridge), so the PX4 SITL API link is on 127.0.0.1 exactly as on
# one machine: the autopilot binds 14580 and sends to 14540, the bridge listens on 14540.
#
# Security: every service authenticates with its own certificate (mutual TLS) and the router
# enforces the access-control policy of services/runtime/security.py. Make the deployment's
# credentials once, before the first `docker compose up`:
#     flightstack credentials ./credentials     (FLIGHTSTACK_CREDENTIALS_DIR to put them elsewhere)
# The router is `flightstack router` (the services' own eclipse-zenoh, as a router, with that
# policy). Local runs take FLIGHTSTACK_CREDENTIALS from the environment (`flightstack sitl` makes
# fresh ones per flight); without it they run an open mesh and say so.
name: flightstack

x-zenoh-client: &zenoh-client
  FLIGHTSTACK_ZENOH_MODE: client
  FLIGHTSTACK_ZENOH_CONNECT: tcp/zenoh:7447  # tls/ with credentials (services/runtime/security.py)
  FLIGHTSTACK_ZENOH_LISTEN: none
  FLIGHTSTACK_VEHICLE: "1"
  FLIGHTSTACK_CREDENTIALS: /credentials

# The control loop's services (bridge, estimator, controller) run at SCHED_FIFO priority
# FLIGHTSTACK_LOOP_RT_PRIORITY (1..99, default 10; 0: the normal scheduler): on a loaded machine a
# woken loop thread runs at once, not after the sim, the recorder or anything else (measured with
# bench/bench_loop.py: p50 -30 %, p99 -45 %). Without CAP_SYS_NICE a service says so and runs at
# normal priority; the kernel's RT throttling leaves the rest of the machine 5 % whatever happens.
x-loop-priority: &loop-priority
  FLIGHTSTACK_RT_PRIORITY: "${FLIGHTSTACK_LOOP_RT_PRIORITY:-10}"

x-credentials: &credentials
  - "${FLIGHTSTACK_CREDENTIALS_DIR:-./credentials}:/credentials:ro"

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
    dockerfile: Dockerfile
  restart: "no"
  stop_signal: SIGTERM
  stop_grace_period: 15s

services:
  zenoh:
    <<: *service
    command: ["flightstack", "router", "--credentials", "/credentials", "--listen", "tcp/0.0.0.0:7447"]
    networks: [flightstack]
    ports: ["7447:7447"]
    volumes: *credentials
    x-local:
      skip: true

  px4_bridge:
    <<: *service
    networks: [flightstack]
    # FLIGHTSTACK_PX4_UORB (a locator, e.g. tcp/127.0.0.1:7456): PX4 over its Zenoh module (uORB)
    # instead of MAVLink, the bridge the router PX4 connects to (flightstack sitl --profile px4-uorb)
    command: ["flightstack", "px4_bridge", "--mavlink", "udpin:127.0.0.1:${FLIGHTSTACK_MAVLINK_API_PORT:-14540}",
              "--uorb", "${FLIGHTSTACK_PX4_UORB:-}"]
    cap_add: [SYS_NICE]  # for FLIGHTSTACK_LOOP_RT_PRIORITY
    environment:
      <<: [*zenoh-client, *loop-priority]
    volumes: *credentials
    depends_on: [zenoh]
    healthcheck: &alive-check
      test: ["CMD", "flightstack", "status", "--wait-alive", "px4_bridge", "--timeout", "5"]
      interval: 10s
      timeout: 8s
      retries: 3
      start_period: 5s
    x-local: *local-mesh

  sim:
    <<: *service
    profiles: [sim]
    command: ["flightstack", "sim", "--instance", "${FLIGHTSTACK_INSTANCE:-0}", "--seed", "${FLIGHTSTACK_SEED:-1}"]
    environment:
      <<: *zenoh-client
    volumes: *credentials
    network_mode: "service:px4_bridge"
    depends_on: [px4_bridge]
    healthcheck:
      <<: *alive-check
      test: ["CMD", "flightstack", "status", "--wait-alive", "sim", "--timeout", "5"]
    x-local: *local-mesh

  px4-sitl:
    # Real PX4 SITL with its built-in SIH quadrotor, in place of the sim (see docker/px4-sitl/).
    profiles: [px4]
    build:
      context: docker/px4-sitl
    image: flightstack-px4-sitl:v1.15.4
    environment:
      PX4_SIM_MODEL: sihsim_quadx
      HEADLESS: "1"
    network_mode: "service:px4_bridge"
    depends_on: [px4_bridge]
    x-local:
      skip: true

  estimator:
    <<: *service
    networks: [flightstack]
    command: ["flightstack", "estimator", "--model", "default"]
    cap_add: [SYS_NICE]  # for FLIGHTSTACK_LOOP_RT_PRIORITY
    environment:
      <<: [*zenoh-client, *loop-priority]
    volumes: *credentials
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
    volumes: *credentials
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
    volumes: ["./flights:/app/flights", "${FLIGHTSTACK_CREDENTIALS_DIR:-./credentials}:/credentials:ro"]
    depends_on: [zenoh]
    healthcheck:
      <<: *alive-check
      test: ["CMD", "flightstack", "status", "--wait-alive", "recorder", "--timeout", "5"]
    x-local:
      <<: *local-mesh
      observer: true  # starts first and stops last: it records everything the others publish

networks:
  flightstack: {}
