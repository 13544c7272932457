# Real PX4 SITL (SIH quadrotor) in the sim's place, from a PX4 SITL build you already have:
#     export FLIGHTSTACK_PX4_SITL=/path/to/PX4-Autopilot/build/px4_sitl_default   # bin/px4 and etc/
#     docker compose -f compose.yaml -f compose.px4.yaml up --exit-code-from controller
#     docker compose run --rm report                         # judged on SIH's ground truth
# (COMPOSE_FILE=compose.yaml:compose.px4.yaml does the same for every command.) The build is
# mounted read-only and run by `flightstack px4` in the image (it needs glibc and libstdc++, as
# Debian bookworm has); like the sim, it shares the vehicle's network namespace with the bridge, so
# the API link is 127.0.0.1:14580 -> 14540. No PX4 build yet: docker/px4-sitl/ builds one from source.
services:
  sim:
    command: ["flightstack", "px4", "--instance", "${FLIGHTSTACK_INSTANCE:-0}", "--px4-sitl", "/px4"]
    volumes:
      - "${FLIGHTSTACK_PX4_SITL:?set FLIGHTSTACK_PX4_SITL to your PX4 SITL build folder (bin/px4 and etc/)}:/px4:ro"
    healthcheck:
      # PX4 is up when its API link's port is bound (PX4 speaks MAVLink here, not Zenoh)
      test: ["CMD", "python3", "-c", "import sys; from services.px4.sitl import px4_running; sys.exit(0 if px4_running(${FLIGHTSTACK_INSTANCE:-0}) else 1)"]
