"""PX4's MAVLink receiver for the offboard setpoints (pure, no I/O): SET_ATTITUDE_TARGET and
SET_POSITION_TARGET_LOCAL_NED into the setpoint the sim's controllers fly, and the offboard
signal (offboard_control_mode) that the commander's offboard-loss failsafe watches.

After src/modules/mavlink/mavlink_receiver.cpp (handle_message_set_attitude_target,
handle_message_set_position_target_local_ned) of the PX4 v1.17 development line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from services.px4 import mavlink as mav
from services.sim.control_math import clip as _clip
from services.sim.dynamics import Plant

NAN = float("nan")


def _finite(*vals: float) -> bool:
    return all(math.isfinite(v) for v in vals)


def _floats(vals, n: int) -> tuple[float, ...] | None:
    """``n`` floats from a sequence, or None when it is not one."""
    try:
        out = tuple(float(v) for v in vals)
    except (TypeError, ValueError):
        return None
    return out if len(out) == n else None


@dataclass
class OffboardSetpoint:
    kind: str  # "attitude", "rates" (SET_ATTITUDE_TARGET) or "trajectory" (SET_POSITION_TARGET_LOCAL_NED)
    t_us: int
    q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)  # unit, body FRD -> NED
    thrust: float = 0.0
    yaw_ff: float = NAN  # attitude: yaw rate feed-forward about NED z, rad/s (NaN: none)
    rates: tuple[float, float, float] = (0.0, 0.0, 0.0)  # rates: body FRD, rad/s
    pos: tuple[float, float, float] = (NAN, NAN, NAN)
    vel: tuple[float, float, float] = (NAN, NAN, NAN)
    acc: tuple[float, float, float] = (NAN, NAN, NAN)
    yaw: float = NAN
    yaw_rate: float = NAN


class OffboardInput:
    """The last offboard setpoint taken and when the offboard signal was last refreshed. Texts
    (PX4's STATUSTEXT) and counters go to the autopilot's outbox and counters."""

    def __init__(self, params: dict[str, float], plant: Plant, texts: list, counters: dict[str, int]) -> None:
        self.params, self.plant, self.texts, self.counters = params, plant, texts, counters
        self.last_signal_us: int | None = None  # last setpoint that refreshed the offboard signal
        self.offboard_attitude = False  # the last offboard_control_mode runs the attitude controller
        self.setpoint: OffboardSetpoint | None = None

    def signal_ok(self, t_us: int) -> bool:
        """The offboard signal: a setpoint with a control flag younger than COM_OF_LOSS_T."""
        return self.last_signal_us is not None and (t_us - self.last_signal_us) <= self.params["COM_OF_LOSS_T"] * 1e6

    def _text(self, t_us: int, severity: int, text: str) -> None:
        self.texts.append((t_us, severity, text))

    def _count(self, key: str) -> None:
        self.counters[key] = self.counters.get(key, 0) + 1

    def set_attitude_target(self, t_us: int, type_mask: int, q, body_rates=(0.0, 0.0, 0.0),
                            thrust: float = 0.0, thrust_body=None) -> bool:
        """As mavlink_receiver.cpp handles SET_ATTITUDE_TARGET: with the attitude used (bit 128
        clear) or roll and pitch rates used (bits 1, 2 clear) the message publishes
        offboard_control_mode, which refreshes the offboard signal whatever its values. The
        setpoint itself: q normalised (PX4's AttitudeControl does), only the yaw rate as a
        feed-forward next to an attitude; without THRUST_BODY_SET ``thrust_body[2] = -thrust``,
        with THROTTLE_IGNORE zero thrust (PX4 leaves thrust_body at 0). A setpoint PX4 would pass on
        with non-finite or zero-norm values is counted and not used (the previous one stays).
        Returns True when the setpoint was taken."""
        if self.params["MAV_FWDEXTSP"] < 0.5:
            self._count("setpoints_ignored_fwdextsp")
            return False
        attitude = not type_mask & mav.ATT_IGNORE_ATTITUDE
        rates_used = not type_mask & (mav.ATT_IGNORE_ROLL_RATE | mav.ATT_IGNORE_PITCH_RATE)
        if not (attitude or rates_used):
            self._count("setpoints_no_control_flag")
            return False
        self.last_signal_us = t_us  # offboard_control_mode published
        self.offboard_attitude = attitude
        if attitude and type_mask & mav.ATT_THRUST_BODY_SET:
            tb = _floats(thrust_body, 3) if thrust_body is not None else (0.0, 0.0, 0.0)
            thr = NAN if tb is None else -tb[2]
        elif type_mask & mav.ATT_IGNORE_THROTTLE:
            thr = 0.0
        else:
            thr = float(thrust)
        if attitude:
            qv = _floats(q, 4)
            n = math.sqrt(sum(v * v for v in qv)) if qv is not None and _finite(*qv) else 0.0
            yaw_ff = NAN if type_mask & mav.ATT_IGNORE_YAW_RATE else float(body_rates[2])
            if n < 1e-6 or not math.isfinite(thr):
                self._count("setpoints_invalid")
                return False
            self.setpoint = OffboardSetpoint("attitude", t_us, q=tuple(v / n for v in qv),  # type: ignore[arg-type]
                                             thrust=_clip(thr, 0.0, 1.0),
                                             yaw_ff=yaw_ff if math.isfinite(yaw_ff) else NAN)
        else:
            r = _floats(body_rates, 3)
            if r is None or not _finite(*r, thr):
                self._count("setpoints_invalid")
                return False
            rates = (r[0], r[1], 0.0 if type_mask & mav.ATT_IGNORE_YAW_RATE else r[2])
            self.setpoint = OffboardSetpoint("rates", t_us, rates=rates, thrust=_clip(thr, 0.0, 1.0))
        self._count("attitude_setpoints")
        return True

    def set_position_target(self, t_us: int, frame: int, type_mask: int, pos, vel=(0.0, 0.0, 0.0),
                            yaw: float = 0.0, yaw_rate: float = 0.0, acc=(0.0, 0.0, 0.0)) -> bool:
        """As mavlink_receiver.cpp handles SET_POSITION_TARGET_LOCAL_NED: LOCAL_NED takes each
        field not ignored; BODY_NED takes velocity (all three axes or none) and acceleration
        rotated by the attitude, never a position; another frame, FORCE_SET with an acceleration,
        or no finite position, velocity or acceleration is refused with PX4's STATUSTEXT. Any
        finite control field refreshes the offboard signal; an infinite value makes the setpoint
        unused (counted). Returns True when the setpoint was taken."""
        if self.params["MAV_FWDEXTSP"] < 0.5:
            self._count("setpoints_ignored_fwdextsp")
            return False
        crit = mav.MAV_SEVERITY_CRITICAL
        m = type_mask
        if frame == mav.MAV_FRAME_LOCAL_NED:
            p3 = tuple(NAN if m & (1 << i) else float(pos[i]) for i in range(3))
            v3 = tuple(NAN if m & (1 << (i + 3)) else float(vel[i]) for i in range(3))
            a3 = tuple(NAN if m & (1 << (i + 6)) else float(acc[i]) for i in range(3))
        elif frame == mav.MAV_FRAME_BODY_NED:
            p3 = (NAN, NAN, NAN)
            v3 = (NAN, NAN, NAN)
            a3 = (NAN, NAN, NAN)
            if not m & (mav.POS_IGNORE_VX | mav.POS_IGNORE_VY | mav.POS_IGNORE_VZ):
                v3 = self._body_to_ned(float(vel[0]), float(vel[1]), float(vel[2]))
            if not m & mav.POS_IGNORE_ACC:
                a3 = self._body_to_ned(float(acc[0]), float(acc[1]), float(acc[2]))
        else:
            self._text(t_us, crit, f"SET_POSITION_TARGET_LOCAL_NED coordinate frame {frame} unsupported")
            self._count("setpoints_rejected_frame")
            return False
        yw = NAN if m & mav.POS_IGNORE_YAW else float(yaw)
        yr = NAN if m & mav.POS_IGNORE_YAW_RATE else float(yaw_rate)
        use_pos, use_vel, use_acc = (any(math.isfinite(v) for v in t) for t in (p3, v3, a3))
        if use_acc and m & mav.POS_FORCE_SET:
            self._text(t_us, crit, "SET_POSITION_TARGET_LOCAL_NED force not supported")
            self._count("setpoints_rejected_force")
            return False
        if not (use_pos or use_vel or use_acc):
            self._text(t_us, crit, "SET_POSITION_TARGET_LOCAL_NED invalid")
            self._count("setpoints_no_control_flag")
            return False
        self.last_signal_us = t_us  # offboard_control_mode published
        self.offboard_attitude = True
        if any(math.isinf(v) for v in (*p3, *v3, *a3, yw, yr)):
            self._count("setpoints_invalid")
            return False
        self.setpoint = OffboardSetpoint("trajectory", t_us, pos=p3, vel=v3, acc=a3,  # type: ignore[arg-type]
                                         yaw=yw, yaw_rate=yr)
        self._count("position_setpoints")
        return True

    def _body_to_ned(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        pl = self.plant
        qw, qx, qy, qz = pl.qw, pl.qx, pl.qy, pl.qz
        return (
            (1 - 2 * (qy * qy + qz * qz)) * x + 2 * (qx * qy - qw * qz) * y + 2 * (qx * qz + qw * qy) * z,
            2 * (qx * qy + qw * qz) * x + (1 - 2 * (qx * qx + qz * qz)) * y + 2 * (qy * qz - qw * qx) * z,
            2 * (qx * qz - qw * qy) * x + 2 * (qy * qz + qw * qx) * y + (1 - 2 * (qx * qx + qy * qy)) * z,
        )
