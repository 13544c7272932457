"""The stack's setpoints and commands as the uORB samples PX4's Zenoh module takes. Pure: the
shell puts the (topic, payload) pairs returned here on PX4's in-keys.

What PX4's mavlink_receiver.cpp publishes for SET_ATTITUDE_TARGET and
SET_POSITION_TARGET_LOCAL_NED, we publish ourselves: offboard_control_mode (the offboard signal:
which loops run) and then vehicle_attitude_setpoint or trajectory_setpoint, in that order, every
time. A vehicle command is a vehicle_command addressed to PX4 (its system id, component 1; PX4
drops one addressed elsewhere without an ack), from our ids, marked external.

Setpoints come here only through the gate (gate.py: finite, in range, fresh, from the holder);
the ``timestamp`` fields carry PX4's clock as we estimate it (PX4's Zenoh subscriber stamps
samples itself on arrival, src/modules/zenoh/subscribers).
"""

from __future__ import annotations

import math

from services.px4_bridge.commands import Send
from services.px4_bridge.gate import AttitudeCommand, PositionCommand

from .codec import Registry

NAN = float("nan")
PX4_COMPONENT = 1  # MAV_COMP_ID_AUTOPILOT1: the commander's own id (vehicle_command.target_component)


class UorbOutbound:
    def __init__(self, registry: Registry | None = None, source_system: int = 245, source_component: int = 190):
        reg = registry or Registry.default()
        self._ocm = reg.codec("OffboardControlMode")
        self._att = reg.codec("VehicleAttitudeSetpoint")
        self._traj = reg.codec("TrajectorySetpoint")
        self._cmd = reg.codec("VehicleCommand")
        self.hashes = {"offboard_control_mode": self._ocm.hash, "vehicle_attitude_setpoint": self._att.hash,
                       "trajectory_setpoint": self._traj.hash, "vehicle_command": self._cmd.hash}
        self.types = {"offboard_control_mode": "OffboardControlMode",
                      "vehicle_attitude_setpoint": "VehicleAttitudeSetpoint",
                      "trajectory_setpoint": "TrajectorySetpoint", "vehicle_command": "VehicleCommand"}
        self.source_system = source_system
        self.source_component = source_component

    def attitude(self, cmd: AttitudeCommand, px4_us: int) -> list[tuple[str, bytes]]:
        """An attitude with thrust: the attitude loop runs (body rates given: only their yaw rate
        is a feed-forward, as PX4 takes SET_ATTITUDE_TARGET)."""
        # a multicopter pushes along body -z
        tb = cmd.thrust_body if cmd.thrust_body is not None else (0.0, 0.0, -(cmd.thrust or 0.0))
        yaw_rate = cmd.body_rates[2] if cmd.body_rates is not None else 0.0
        return [
            ("offboard_control_mode", self._ocm.encode({"timestamp": px4_us, "attitude": True})),
            ("vehicle_attitude_setpoint", self._att.encode({
                "timestamp": px4_us, "yaw_sp_move_rate": yaw_rate, "q_d": cmd.q_wxyz, "thrust_body": tb})),
        ]

    def position(self, cmd: PositionCommand, px4_us: int) -> list[tuple[str, bytes]]:
        """A NED position (and the velocities given) for PX4's own position controller."""
        vel = tuple(NAN if v is None else v for v in cmd.velocity_ned_m_s)
        return [
            ("offboard_control_mode", self._ocm.encode({
                "timestamp": px4_us, "position": True, "velocity": any(math.isfinite(v) for v in vel)})),
            ("trajectory_setpoint", self._traj.encode({
                "timestamp": px4_us, "position": cmd.position_ned_m, "velocity": vel,
                "acceleration": (NAN, NAN, NAN), "jerk": (NAN, NAN, NAN), "yaw": cmd.yaw_rad, "yawspeed": NAN})),
        ]

    def command(self, send: Send, target_system: int, px4_us: int) -> tuple[str, bytes] | None:
        """A command transaction's send as vehicle_command; None for what uORB has no message
        for (parameters; a heartbeat request: vehicle_status arrives on every change anyway)."""
        if send.kind != "command_long":
            return None
        p = tuple(send.params) + (0.0,) * (7 - len(send.params))
        return ("vehicle_command", self._cmd.encode({
            "timestamp": px4_us, "param1": p[0], "param2": p[1], "param3": p[2], "param4": p[3],
            "param5": p[4], "param6": p[5], "param7": p[6], "command": send.command,
            "target_system": target_system, "target_component": PX4_COMPONENT,
            "source_system": self.source_system, "source_component": self.source_component,
            "confirmation": send.confirmation, "from_external": True}))
