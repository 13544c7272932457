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
    """One key of a vehicle. ``owners``: the identities that publish on it (a query key: that
    answer it), the only ones Zenoh's access control lets do so; ``readers``: the services that
    subscribe to it live (a query key: the identities allowed to ask). Both are checked against
    the services' code by a test; the recorder records every pub/sub key besides."""

    name: str
    suffix: str
    schema: type[m.Message]
    owners: tuple[str, ...]
    readers: tuple[str, ...]
    rate: str
    kind: str = "pub/sub"  # or "query" (request schema; reply schema in `reply`)
    reply: type[m.Message] | None = None
    note: str = ""

    def key(self, vehicle: str) -> str:
        return f"{vehicle_prefix(vehicle)}/{self.suffix}"


def vehicle_prefix(vehicle: str) -> str:
    vehicle = str(vehicle)
    if not _VEHICLE_RE.match(vehicle):
        raise ValueError(f"vehicle id {vehicle!r} must match {_VEHICLE_RE.pattern}")
    return f"{ROOT}/{vehicle}"


from schemas.names import BRIDGE, CONTROLLER, ESTIMATOR, OBSERVER, OPERATOR, SIM  # noqa: E402

EVERY_SERVICE = "every service"

IMU = Topic("imu", "sensors/imu", m.ImuSample, (BRIDGE,), (ESTIMATOR,), "250 Hz")
LOCAL_POSITION = Topic("local_position", "sensors/local_position", m.LocalPosition, (BRIDGE,),
                       (ESTIMATOR, CONTROLLER), "50 Hz")
BARO = Topic("baro", "sensors/baro", m.BaroAltitude, (BRIDGE,), (ESTIMATOR,), "50 Hz")
GPS = Topic("gps", "sensors/gps", m.GpsSample, (BRIDGE,), (ESTIMATOR,), "10 Hz")
ATTITUDE = Topic("attitude", "px4/attitude", m.Px4Attitude, (BRIDGE,), (ESTIMATOR, CONTROLLER), "50 Hz")
VEHICLE_STATUS = Topic("vehicle_status", "px4/status", m.VehicleStatus, (BRIDGE,),
                       (ESTIMATOR, CONTROLLER, OBSERVER), "10 Hz and on change")
STATUSTEXT = Topic("statustext", "px4/statustext", m.StatusText, (BRIDGE,), (CONTROLLER,), "on event")
COMMAND_ACK = Topic("command_ack", "px4/command_ack", m.CommandAck, (BRIDGE,), (), "on event")
ATTITUDE_SETPOINT = Topic("attitude_setpoint", "cmd/attitude_setpoint", m.AttitudeSetpoint, (CONTROLLER,),
                          (BRIDGE, ESTIMATOR), "50-250 Hz")
POSITION_SETPOINT = Topic("position_setpoint", "cmd/position_setpoint", m.PositionSetpoint, (CONTROLLER,),
                          (BRIDGE,), "50 Hz")
# one command key per asking identity, which the access control gives to that identity alone: the
# key a request came on is who asked, as the mesh authenticated it (services/px4_bridge/commands.py)
VEHICLE_COMMAND = Topic("vehicle_command", "cmd/vehicle_command", m.VehicleCommandRequest, (BRIDGE,),
                        (CONTROLLER,), "on demand", kind="query", reply=m.VehicleCommandResult,
                        note="the controller's commands")
OPERATOR_COMMAND = Topic("operator_command", "cmd/operator_command", m.VehicleCommandRequest, (BRIDGE,),
                         (OPERATOR,), "on demand", kind="query", reply=m.VehicleCommandResult,
                         note="the operator's: the only way to a dangerous command (forced arm or disarm in the "
                              "air, a safety parameter)")
ESTIMATOR_STATE = Topic("estimator_state", "estimator/state", m.EstimatorState, (ESTIMATOR,), (CONTROLLER,),
                        "IMU rate (250 Hz)")
ESTIMATOR_COVARIANCE = Topic("estimator_covariance", "estimator/covariance", m.EstimatorCovariance, (ESTIMATOR,),
                             (), "10 Hz", note="off the loop's key, to keep the estimate lean")
LOOP_LATENCY = Topic("loop_latency", "px4/loop_latency", m.LoopLatency, (BRIDGE,), (), "1 Hz",
                     note="IMU datagram in -> setpoint datagram out, per hop")
CONTROLLER_STATUS = Topic("controller_status", "controller/status", m.ControllerStatus, (CONTROLLER,),
                          (OBSERVER,), "10 Hz and on change")
GROUND_TRUTH = Topic("ground_truth", "sim/ground_truth", m.GroundTruth, (SIM,), (), "100 Hz",
                     note="for reports and plots, never the loop")
PX4_GROUND_TRUTH = Topic("px4_ground_truth", "px4/ground_truth", m.GroundTruth, (BRIDGE,), (), "50 Hz",
                         note="PX4 SIH only (HIL_STATE_QUATERNION)")
# where a simulator's ground truth comes from, in order of preference (reports, plots; never the loop)
TRUTH_TOPICS = (GROUND_TRUTH, PX4_GROUND_TRUTH)
SERVICE_STATUS = Topic("service_status", "health/*", m.ServiceStatus, (EVERY_SERVICE,), (OBSERVER,), "1 Hz",
                       note="health/<service>: only that service may publish it")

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
    ESTIMATOR_COVARIANCE,
    LOOP_LATENCY,
    CONTROLLER_STATUS,
    GROUND_TRUTH,
    PX4_GROUND_TRUTH,
    SERVICE_STATUS,
)
BY_NAME: dict[str, Topic] = {t.name: t for t in TOPICS}
# Streams whose newest sample replaces the last: published best-effort, so on a lossy link (the
# mesh's QUIC, `--mesh-link quic`) a lost sample is not resent and delays none after it; on TCP,
# TLS and loopback nothing changes (they deliver best-effort samples as reliably as any). Events,
# status on change, health and commands stay reliable.
BEST_EFFORT: frozenset[str] = frozenset(t.name for t in (
    IMU, LOCAL_POSITION, BARO, GPS, ATTITUDE, ATTITUDE_SETPOINT, POSITION_SETPOINT, ESTIMATOR_STATE,
    ESTIMATOR_COVARIANCE, GROUND_TRUTH, PX4_GROUND_TRUTH))


def health_key(vehicle: str, service: str) -> str:
    return f"{vehicle_prefix(vehicle)}/health/{service}"


def liveliness_key(vehicle: str, service: str) -> str:
    return f"{vehicle_prefix(vehicle)}/alive/{service}"


def liveliness_pattern(vehicle: str | None = None) -> str:
    return f"{vehicle_prefix(vehicle)}/alive/*" if vehicle is not None else f"{ROOT}/*/alive/*"


def all_keys(vehicle: str) -> str:
    return f"{vehicle_prefix(vehicle)}/**"


def markdown_table(vehicle: str = "<vehicle>") -> str:
    """The key table of the README (``flightstack keys --markdown``)."""
    rows = ["| key | schema | owners | readers | rate | note |", "|---|---|---|---|---|---|"]
    for t in TOPICS:
        schema = t.schema.__name__ + (f" -> {t.reply.__name__}" if t.reply else "")
        owners = ", ".join(t.owners) + (" (answers)" if t.kind == "query" else "")
        readers = ", ".join(t.readers) + (" (ask)" if t.kind == "query" and t.readers else "")
        rows.append(f"| `{ROOT}/{vehicle}/{t.suffix}` | {schema} ({t.kind}) | {owners} | {readers or '-'} | "
                    f"{t.rate} | {t.note} |")
    rows.append(f"| `{ROOT}/{vehicle}/alive/<service>` | liveliness token | every service | launcher, tests, CLI | "
                f"while alive | |")
    return "\n".join(rows) + "\n\nThe recorder records every pub/sub key besides.\n"


def text_table(vehicle: str = "<vehicle>") -> str:
    """The key table for a terminal (``flightstack keys``)."""
    rows = [("key", "schema", "owners", "readers", "rate")]
    for t in TOPICS:
        rows.append((f"{ROOT}/{vehicle}/{t.suffix}", t.schema.__name__ + (f" -> {t.reply.__name__}" if t.reply else ""),
                     ",".join(t.owners), ",".join(t.readers) or "-", t.rate))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows)
