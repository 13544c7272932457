"""Checked setpoints (the gate's AttitudeCommand / PositionCommand) as MAVLink:
SET_ATTITUDE_TARGET and SET_POSITION_TARGET_LOCAL_NED fields (pure), and the sender the forwarder
(outbound.py) uses on the MAVLink link, packing with the shell's encoder under its lock."""

from __future__ import annotations

from collections.abc import Callable

from services.px4 import mavlink as mav
from services.px4_bridge.gate import AttitudeCommand, PositionCommand

# --- to MAVLink fields ----------------------------------------------------------------------


def attitude_target_fields(cmd: AttitudeCommand) -> dict:
    """type_mask and field values of SET_ATTITUDE_TARGET for a checked command.

    Body rates are ignored (bits 1|2|4) unless given; with ``thrust_body`` the THRUST_BODY_SET
    bit (32) is set and ``thrust`` carries -thrust_body[2] for readers without the extension.
    """
    mask = 0
    if cmd.body_rates is None:
        mask |= mav.ATT_IGNORE_ROLL_RATE | mav.ATT_IGNORE_PITCH_RATE | mav.ATT_IGNORE_YAW_RATE
        rates = (0.0, 0.0, 0.0)
    else:
        rates = cmd.body_rates
    if cmd.thrust_body is not None:
        mask |= mav.ATT_THRUST_BODY_SET
        thrust_body = cmd.thrust_body
        thrust = min(1.0, max(0.0, -thrust_body[2]))
    else:
        thrust_body = (0.0, 0.0, 0.0)
        thrust = cmd.thrust
    return {"type_mask": mask, "q": cmd.q_wxyz, "body_rates": rates, "thrust": thrust, "thrust_body": thrust_body}


def position_target_fields(cmd: PositionCommand) -> dict:
    """type_mask and field values of SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED):
    2552 (position + yaw) with the velocity-ignore bit cleared for each velocity given."""
    mask = mav.POS_TYPE_MASK_POSITION_YAW
    vel = []
    for v, bit in zip(cmd.velocity_ned_m_s, (mav.POS_IGNORE_VX, mav.POS_IGNORE_VY, mav.POS_IGNORE_VZ), strict=True):
        if v is not None:
            mask &= ~bit
            vel.append(v)
        else:
            vel.append(0.0)
    return {"type_mask": mask, "frame": mav.MAV_FRAME_LOCAL_NED, "position": cmd.position_ned_m,
            "velocity": tuple(vel), "yaw": cmd.yaw_rad}


class MavlinkSetpoints:
    """Checked setpoints as MAVLink, packed with the shell's encoder and sent under its lock."""

    def __init__(self, send_packed: Callable[[Callable], bool], target: Callable[[], tuple[int, int]],
                 time_boot_ms: Callable[[], int]) -> None:
        self._send_packed = send_packed
        self._target = target
        self._time_boot_ms = time_boot_ms

    def attitude(self, cmd: AttitudeCommand) -> bool:
        f = attitude_target_fields(cmd)
        ts, tc = self._target()
        tbm = self._time_boot_ms()
        return self._send_packed(lambda enc: mav.pack_set_attitude_target(
            enc, tbm, ts, tc, f["type_mask"], f["q"], f["body_rates"], f["thrust"], f["thrust_body"]))

    def position(self, cmd: PositionCommand) -> bool:
        f = position_target_fields(cmd)
        ts, tc = self._target()
        (x, y, z), (vx, vy, vz) = f["position"], f["velocity"]
        msg = mav.mavlink.MAVLink_set_position_target_local_ned_message(
            self._time_boot_ms(), ts, tc, f["frame"], f["type_mask"], x, y, z, vx, vy, vz, 0.0, 0.0, 0.0,
            f["yaw"], 0.0)
        return self._send_packed(msg.pack)
