# A PX4 SITL build folder (SIH quadrotor, no Gazebo) from PX4's source, for compose.px4.yaml when
# you have no PX4 build of your own. It needs PX4's build image and GitHub (neither reachable from
# this repository's CI, which mounts an existing build instead):
#     docker build -t px4-sitl-build docker/px4-sitl
#     docker create --name px4-sitl-build px4-sitl-build true && docker cp px4-sitl-build:/px4 ./px4-sitl
#     docker rm px4-sitl-build && export FLIGHTSTACK_PX4_SITL=$PWD/px4-sitl
# The folder holds bin/px4 (with its px4-<module> links) and etc/ (PX4's ROMFS), what
# `flightstack px4` and `flightstack sitl --px4-sitl` start.
FROM px4io/px4-dev-base-jammy:2024-05-18 AS build
ARG PX4_REF=v1.15.4
RUN git clone --depth 1 --branch ${PX4_REF} --recurse-submodules --shallow-submodules \
        https://github.com/PX4/PX4-Autopilot.git /src \
 && cd /src && make px4_sitl_default \
 && mkdir /px4 && cp -a build/px4_sitl_default/bin build/px4_sitl_default/etc /px4/

FROM scratch
COPY --from=build /px4 /px4
