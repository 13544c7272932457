"""Zenoh key expressions, built in one place and namespaced per vehicle: ``uav/<vehicle>/...``.

``TOPICS`` is the table of record: the README's key table is generated from it
(``flightstack keys --markdown``) and the recorder subscribes to every entry.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from schemas import messages as m

ROOT = "uav"
_VEHICLE_RE = re.compile(r"^[A-Za-z0-9_-]+$")


@dataclass(frozen=True)
class Topic:
    name: str
    suffix: str
    schema: type[m.Message]
    publisher: str
    subscribers: str
    rate: str
    kind: str = "pub/sub"  # or "query" (request schema; reply schema in `reply`)
    reply: type[m.Message] | None = None

    def key(self, vehicle: str) -> str:
        return f"{vehicle_prefix(vehicle)}/{self.suffix}"


def vehicle_prefix(vehicle: str) -> str:
    vehicle = str(vehicle)
    if not _VEHICLE_RE.match(vehicle):
        raise ValueError(f"vehicle id {vehicle!r} must match {_VEHICLE_RE.pattern}")
    return f"{ROOT}/{vehicle}"


IMU = Topic("imu", "sensors/imu", m.ImuSample, "px4_bridge", "estimator, recorder", "250 Hz")
LOCAL_POSITION = Topic(
    "local_position", "sensors/local_position", m.LocalPosition, "px4_bridge",
    "estimator, controller, recorder", "50 Hz",
)
BARO = Topic("baro", "sensors/baro", m.BaroAltitude, "px4_bridge", "estimator, recorder", "50 Hz")
GPS = Topic("gps", "sensors/gps", m.GpsSample, "px4_bridge", "estimator, recorder", "10 Hz")
ATTITUDE = Topic("attitude", "px4/attitude", m.Px4Attitude, "px4_bridge", "recorder", "50 Hz")
VEHICLE_STATUS = Topic(
    "vehicle_status", "px4/status", m.VehicleStatus, "px4_bridge", "controller, recorder",
    "5 Hz and on change",
)
STATUSTEXT = Topic(
    "statustext", "px4/statustext", m.StatusText, "px4_bridge", "controller, recorder", "on event"
)
COMMAND_ACK = Topic("command_ack", "px4/command_ack", m.CommandAck, "px4_bridge", "recorder", "on event")
ATTITUDE_SETPOINT = Topic(
    "attitude_setpoint", "cmd/attitude_setpoint", m.AttitudeSetpoint, "controller",
    "px4_bridge, recorder", "50-250 Hz",
)
POSITION_SETPOINT = Topic(
    "position_setpoint", "cmd/position_setpoint", m.PositionSetpoint, "controller",
    "px4_bridge, recorder", "50 Hz",
)
VEHICLE_COMMAND = Topic(
    "vehicle_command", "cmd/vehicle_command", m.VehicleCommandRequest, "px4_bridge (queryable)",
    "controller, CLI", "on demand", kind="query", reply=m.VehicleCommandResult,
)
OPERATOR_COMMAND = Topic(
    "operator_command", "cmd/operator_command", m.VehicleCommandRequest, "px4_bridge (queryable)",
    "an operator (flightstack cmd)", "on demand", kind="query", reply=m.VehicleCommandResult,
)
ESTIMATOR_STATE = Topic(
    "estimator_state", "estimator/state", m.EstimatorState, "estimator", "controller, recorder",
    "IMU rate (250 Hz)",
)
CONTROLLER_STATUS = Topic(
    "controller_status", "controller/status", m.ControllerStatus, "controller", "recorder, CLI",
    "10 Hz and on change",
)
GROUND_TRUTH = Topic(
    "ground_truth", "sim/ground_truth", m.GroundTruth, "sim", "recorder, reports", "100 Hz"
)
PX4_GROUND_TRUTH = Topic(
    "px4_ground_truth", "px4/ground_truth", m.GroundTruth, "px4_bridge (PX4 SIH only)", "recorder, reports", "50 Hz"
)
# where a simulator's ground truth comes from, in order of preference (reports, plots; never the loop)
TRUTH_TOPICS = (GROUND_TRUTH, PX4_GROUND_TRUTH)
SERVICE_STATUS = Topic(
    "service_status", "health/*", m.ServiceStatus, "every service", "recorder, CLI", "1 Hz"
)

TOPICS: tuple[Topic, ...] = (
    IMU,
    LOCAL_POSITION,
    BARO,
    GPS,
    ATTITUDE,
    VEHICLE_STATUS,
    STATUSTEXT,
    COMMAND_ACK,
    ATTITUDE_SETPOINT,
    POSITION_SETPOINT,
    VEHICLE_COMMAND,
    OPERATOR_COMMAND,
    ESTIMATOR_STATE,
    CONTROLLER_STATUS,
    GROUND_TRUTH,
    PX4_GROUND_TRUTH,
    SERVICE_STATUS,
)


def health_key(vehicle: str, service: str) -> str:
    return f"{vehicle_prefix(vehicle)}/health/{service}"


def liveliness_key(vehicle: str, service: str) -> str:
    return f"{vehicle_prefix(vehicle)}/alive/{service}"


def liveliness_pattern(vehicle: str | None = None) -> str:
    return f"{vehicle_prefix(vehicle)}/alive/*" if vehicle is not None else f"{ROOT}/*/alive/*"


def all_keys(vehicle: str) -> str:
    return f"{vehicle_prefix(vehicle)}/**"


def markdown_table(vehicle: str = "<vehicle>") -> str:
    rows = ["| key | schema | publisher | subscribers | rate |", "|---|---|---|---|---|"]
    for t in TOPICS:
        schema = t.schema.__name__ + (f" -> {t.reply.__name__}" if t.reply else "")
        key = f"{ROOT}/{vehicle}/{t.suffix}"
        rows.append(f"| `{key}` | {schema} ({t.kind}) | {t.publisher} | {t.subscribers} | {t.rate} |")
    alive = f"`{ROOT}/{vehicle}/alive/<service>`"
    rows.append(f"| {alive} | liveliness token | every service | launcher, tests, CLI | while alive |")
    return "\n".join(rows)
