# Real PX4 SITL with the built-in SIH quadrotor (no Gazebo), for `docker compose --profile px4`.
# It shares the bridge's network namespace (compose.yaml), so its API link is the usual
# 127.0.0.1: PX4 binds 14580 and sends to 14540.
FROM px4io/px4-dev-base-jammy:2024-05-18 AS build
ARG PX4_REF=v1.15.4
RUN git clone --depth 1 --branch ${PX4_REF} --recurse-submodules --shallow-submodules \
        https://github.com/PX4/PX4-Autopilot.git /px4 \
 && cd /px4 && make px4_sitl_default

FROM px4io/px4-dev-base-jammy:2024-05-18
COPY --from=build /px4/build/px4_sitl_default /px4/build/px4_sitl_default
COPY --from=build /px4/ROMFS /px4/ROMFS
RUN useradd --create-home --uid 10002 px4 && chown -R px4 /px4
USER px4
WORKDIR /px4/build/px4_sitl_default
ENV PX4_SIM_MODEL=sihsim_quadx HEADLESS=1
# -d: no interactive shell. Instance 0: API link 14580 -> 14540.
CMD ["./bin/px4", "-d", "-s", "etc/init.d-posix/rcS", "etc"]
