"""The names every process must agree on, in one place: the services (each one process, one
mesh identity, one loopback port in the default mesh), the tools' identities, and the vehicle
commands the bridge answers (``VehicleCommandRequest.command``)."""

from __future__ import annotations

SIM, BRIDGE, ESTIMATOR, CONTROLLER, RECORDER = "sim", "px4_bridge", "estimator", "controller", "recorder"
SERVICES = (SIM, BRIDGE, ESTIMATOR, CONTROLLER, RECORDER)
OPERATOR, OBSERVER = "operator", "observer"  # `flightstack cmd`, `flightstack status`
ROUTER = "router"  # `flightstack router`

ARM, DISARM, SET_MODE, LAND, GET_PARAM, SET_PARAM = "arm", "disarm", "set_mode", "land", "get_param", "set_param"
COMMANDS = (ARM, DISARM, SET_MODE, LAND, GET_PARAM, SET_PARAM)
