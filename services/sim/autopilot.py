"""The emulated PX4: commander (arming, modes, offboard signal, failsafe, land detector,
auto-disarm), a small navigator (Hold, Takeoff, Land, Return), the position controller and the
inner loops (attitude P on the quaternion error -> rate setpoint, rate PID -> torque, mixer ->
motors). Pure: no I/O, no clock; every entry point takes the sim time ``t_us``.

The rules follow ../shared/px4-reference.md (PX4 v1.17 development line, observed on SITL);
both the batch API and the MAVLink shell drive this same object.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from services.sim.dynamics import Plant
from services.sim.params import SimParams

# --- PX4 enums (msg/versioned/VehicleStatus.msg, px4_custom_mode.h, MAVLink) ------------------

NAV_STATE_NAMES: dict[int, str] = {
    0: "MANUAL", 1: "ALTCTL", 2: "POSCTL", 3: "AUTO_MISSION", 4: "AUTO_LOITER", 5: "AUTO_RTL",
    6: "POSITION_SLOW", 8: "ALTITUDE_CRUISE", 10: "ACRO", 12: "DESCEND", 13: "TERMINATION",
    14: "OFFBOARD", 15: "STAB", 17: "AUTO_TAKEOFF", 18: "AUTO_LAND", 19: "AUTO_FOLLOW_TARGET",
    20: "AUTO_PRECLAND", 21: "ORBIT", 22: "AUTO_VTOL_TAKEOFF",
}
MANUAL, ALTCTL, POSCTL, AUTO_MISSION, AUTO_LOITER, AUTO_RTL = 0, 1, 2, 3, 4, 5
POSITION_SLOW, ACRO, DESCEND, TERMINATION, OFFBOARD, STAB = 6, 10, 12, 13, 14, 15
AUTO_TAKEOFF, AUTO_LAND, ORBIT = 17, 18, 21

# PX4 display names (used in "Switching to ... is currently not available")
NAV_STATE_DISPLAY: dict[int, str] = {
    MANUAL: "Manual", ALTCTL: "Altitude", POSCTL: "Position", AUTO_MISSION: "Mission",
    AUTO_LOITER: "Hold", AUTO_RTL: "Return", POSITION_SLOW: "Position Slow", ACRO: "Acro",
    DESCEND: "Descend", TERMINATION: "Termination", OFFBOARD: "Offboard", STAB: "Stabilized",
    AUTO_TAKEOFF: "Takeoff", AUTO_LAND: "Land", ORBIT: "Orbit",
}

# custom_mode = main << 16 | sub << 24
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STAB = 1, 2, 3, 4, 5, 6, 7
SUB_READY, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 1, 2, 3, 4, 5, 6

# nav_state -> (main, sub)
NAV_TO_MODE: dict[int, tuple[int, int]] = {
    MANUAL: (MAIN_MANUAL, 0), ALTCTL: (MAIN_ALTCTL, 0), POSCTL: (MAIN_POSCTL, 0),
    POSITION_SLOW: (MAIN_POSCTL, 2), ORBIT: (MAIN_POSCTL, 1), AUTO_MISSION: (MAIN_AUTO, SUB_MISSION),
    AUTO_LOITER: (MAIN_AUTO, SUB_LOITER), AUTO_RTL: (MAIN_AUTO, SUB_RTL), AUTO_TAKEOFF: (MAIN_AUTO, SUB_TAKEOFF),
    AUTO_LAND: (MAIN_AUTO, SUB_LAND), DESCEND: (MAIN_AUTO, SUB_LAND), ACRO: (MAIN_ACRO, 0),
    OFFBOARD: (MAIN_OFFBOARD, 0), STAB: (MAIN_STAB, 0), TERMINATION: (MAIN_MANUAL, 0),
}
# (main, sub) of a DO_SET_MODE -> nav_state
MODE_TO_NAV: dict[tuple[int, int], int] = {
    (MAIN_MANUAL, 0): MANUAL, (MAIN_ALTCTL, 0): ALTCTL, (MAIN_POSCTL, 0): POSCTL,
    (MAIN_POSCTL, 1): ORBIT, (MAIN_POSCTL, 2): POSITION_SLOW, (MAIN_ACRO, 0): ACRO,
    (MAIN_OFFBOARD, 0): OFFBOARD, (MAIN_STAB, 0): STAB,
    (MAIN_AUTO, SUB_TAKEOFF): AUTO_TAKEOFF, (MAIN_AUTO, SUB_LOITER): AUTO_LOITER,
    (MAIN_AUTO, SUB_MISSION): AUTO_MISSION, (MAIN_AUTO, SUB_RTL): AUTO_RTL, (MAIN_AUTO, SUB_LAND): AUTO_LAND,
}
# mode names accepted by the batch API / the bridge's VehicleCommandRequest.mode
MODE_NAMES: dict[str, tuple[int, int]] = {
    "MANUAL": (MAIN_MANUAL, 0), "ALTCTL": (MAIN_ALTCTL, 0), "ALTITUDE": (MAIN_ALTCTL, 0),
    "POSCTL": (MAIN_POSCTL, 0), "POSITION": (MAIN_POSCTL, 0), "ACRO": (MAIN_ACRO, 0),
    "OFFBOARD": (MAIN_OFFBOARD, 0), "STABILIZED": (MAIN_STAB, 0), "STAB": (MAIN_STAB, 0),
    "TAKEOFF": (MAIN_AUTO, SUB_TAKEOFF), "HOLD": (MAIN_AUTO, SUB_LOITER), "LOITER": (MAIN_AUTO, SUB_LOITER),
    "AUTO_LOITER": (MAIN_AUTO, SUB_LOITER), "MISSION": (MAIN_AUTO, SUB_MISSION),
    "RETURN": (MAIN_AUTO, SUB_RTL), "RTL": (MAIN_AUTO, SUB_RTL), "AUTO_RTL": (MAIN_AUTO, SUB_RTL),
    "LAND": (MAIN_AUTO, SUB_LAND), "AUTO_LAND": (MAIN_AUTO, SUB_LAND),
}

# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED, IN_PROGRESS = 0, 1, 2, 3, 4, 5
RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
                5: "IN_PROGRESS", 6: "CANCELLED"}
# MAV_SEVERITY
EMERGENCY, ALERT, CRITICAL, ERROR, WARNING, NOTICE, INFO, DEBUG = range(8)
SEVERITY_NAMES = ["EMERGENCY", "ALERT", "CRITICAL", "ERROR", "WARNING", "NOTICE", "INFO", "DEBUG"]
# MAV_LANDED_STATE
LANDED_UNDEFINED, LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 0, 1, 2, 3, 4
LANDED_STATE_NAMES = {0: "UNDEFINED", 1: "ON_GROUND", 2: "IN_AIR", 3: "TAKEOFF", 4: "LANDING"}
# MAV_STATE
MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL = 3, 4, 5

# MAV_CMD
CMD_NAV_RETURN_TO_LAUNCH, CMD_NAV_LAND, CMD_NAV_TAKEOFF = 20, 21, 22
CMD_DO_SET_MODE, CMD_COMPONENT_ARM_DISARM = 176, 400
FORCE_MAGIC = 21196

# SET_ATTITUDE_TARGET type_mask
ATT_IGNORE_ROLL_RATE, ATT_IGNORE_PITCH_RATE, ATT_IGNORE_YAW_RATE = 1, 2, 4
ATT_THRUST_BODY_SET, ATT_IGNORE_THROTTLE, ATT_IGNORE_ATTITUDE = 32, 64, 128
# SET_POSITION_TARGET_LOCAL_NED
FRAME_LOCAL_NED, FRAME_BODY_NED = 1, 8
POS_FORCE_SET, POS_IGNORE_YAW, POS_IGNORE_YAW_RATE = 512, 1024, 2048

NAN = float("nan")


def custom_mode_of(nav_state: int) -> int:
    main, sub = NAV_TO_MODE.get(nav_state, (0, 0))
    return (main << 16) | (sub << 24)


def base_mode_of(nav_state: int, armed: bool) -> int:
    """HEARTBEAT.base_mode as PX4 builds it (observed: Hold 0x1d, armed Offboard 0x91)."""
    custom, manual, stab, guided, auto = 0x01, 0x40, 0x10, 0x08, 0x04
    b = custom | (0x80 if armed else 0)
    if nav_state in (AUTO_MISSION, AUTO_LOITER, AUTO_RTL, AUTO_TAKEOFF, AUTO_LAND, DESCEND):
        b |= auto | stab | guided
    elif nav_state == OFFBOARD:
        b |= stab
    elif nav_state in (POSCTL, POSITION_SLOW, ORBIT):
        b |= manual | stab | guided
    elif nav_state in (ALTCTL, STAB, MANUAL):
        b |= manual | stab
    elif nav_state in (ACRO, TERMINATION):
        b |= manual
    return b


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def _finite(*vals: float) -> bool:
    return all(math.isfinite(v) for v in vals)


@dataclass
class OffboardSetpoint:
    kind: str  # "attitude" or "position"
    t_us: int
    q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    thrust: float = 0.0
    rates: tuple[float, float, float] | None = None
    attitude_valid: bool = True
    pos: tuple[float, float, float] = (NAN, NAN, NAN)
    vel: tuple[float, float, float] = (NAN, NAN, NAN)
    yaw: float = NAN
    yaw_rate: float = NAN


class Autopilot:
    """The emulated PX4 commander + controllers for one vehicle."""

    def __init__(self, p: SimParams, plant: Plant) -> None:
        self.p = p
        self.plant = plant
        self.params: dict[str, float] = dict(p.px4)
        self.nav_state = AUTO_LOITER
        self.user_intent = AUTO_LOITER
        self.armed = False
        self.failsafe = False
        self.in_air = False
        self.landed_state = LANDED_ON_GROUND
        self.taken_off_since_arming = False
        self.armed_since_us = 0
        self.landed_since_us: int | None = None
        self.contact_since_us: int | None = None
        self.last_signal_us: int | None = None  # last setpoint that refreshes the offboard signal
        self.setpoint: OffboardSetpoint | None = None
        self.texts: list[tuple[int, int, str]] = []  # outbox: (t_us, severity, text)
        self.acks: list[tuple[int, int, int]] = []  # outbox: (t_us, command, result)
        self.counters: dict[str, int] = {}
        self.home = (plant.x, plant.y, plant.z)
        self.status_changes = 0  # increments on every externally visible state change
        self.hover_thrust = p.hover_thrust()  # PX4's hover thrust estimate (converged)
        # controller state
        self._att_sp = (1.0, 0.0, 0.0, 0.0)
        self._thrust_sp = 0.0
        self._rates_ff: tuple[float, float, float] | None = None
        self._rate_int = [0.0, 0.0, 0.0]
        self._prev_rates = (0.0, 0.0, 0.0)
        self._vel_int = [0.0, 0.0, 0.0]
        self._hold_pos: tuple[float, float, float] | None = None
        self._hold_yaw = 0.0
        self._rtl_phase = ""
        self._rtl_alt = 0.0
        self._rtl_phase_since = 0
        self._land_xy: tuple[float, float] | None = None
        self.torque_sp = (0.0, 0.0, 0.0)
        self.rate_sp = (0.0, 0.0, 0.0)

    # --- small helpers ------------------------------------------------------------------

    def _text(self, t_us: int, severity: int, text: str) -> None:
        self.texts.append((t_us, severity, text))

    def _count(self, key: str) -> None:
        self.counters[key] = self.counters.get(key, 0) + 1

    def _set_nav(self, nav: int, t_us: int) -> None:
        if nav != self.nav_state:
            self.nav_state = nav
            self.status_changes += 1
            self._enter_mode(nav, t_us)

    def _enter_mode(self, nav: int, t_us: int) -> None:
        pl = self.plant
        yaw = pl.euler()[2]
        self._hold_pos = (pl.x, pl.y, pl.z)
        self._hold_yaw = yaw
        self._land_xy = (pl.x, pl.y)
        if nav == AUTO_RTL:
            self._rtl_phase = "climb"
            self._rtl_phase_since = t_us
            h = self.home[2] - pl.z
            d = math.hypot(pl.x - self.home[0], pl.y - self.home[1])
            ret = self.params["RTL_RETURN_ALT"]
            cone = self.params["RTL_CONE_ANG"]
            if 0.0 < cone < 90.0:
                ret = min(ret, max(d / math.tan(math.radians(cone)), 2.0))
            self._rtl_alt = max(h, ret)

    @property
    def nav_state_name(self) -> str:
        return NAV_STATE_NAMES.get(self.nav_state, f"NAV_{self.nav_state}")

    @property
    def custom_mode(self) -> int:
        return custom_mode_of(self.nav_state)

    @property
    def base_mode(self) -> int:
        return base_mode_of(self.nav_state, self.armed)

    @property
    def system_status(self) -> int:
        if self.failsafe:
            return MAV_STATE_CRITICAL
        return MAV_STATE_ACTIVE if self.armed else MAV_STATE_STANDBY

    def signal_ok(self, t_us: int) -> bool:
        """The offboard signal: a setpoint with a control flag younger than COM_OF_LOSS_T."""
        return self.last_signal_us is not None and (t_us - self.last_signal_us) <= self.params["COM_OF_LOSS_T"] * 1e6

    def estimator_ready(self, t_us: int) -> bool:
        return t_us >= self.p.boot_arming_delay_s * 1e6

    def prearm_ok(self, t_us: int) -> bool:
        """What PX4 reports in SYS_STATUS' MAV_SYS_STATUS_PREARM_CHECK health bit: arming would
        pass its checks now in the current mode (OFFBOARD also needs the offboard signal)."""
        return self.estimator_ready(t_us) and (self.nav_state != OFFBOARD or self.signal_ok(t_us))

    # --- parameters ---------------------------------------------------------------------

    def set_param(self, name: str, value: float) -> bool:
        if name not in self.params or not math.isfinite(value):
            return False
        self.params[name] = float(value)
        if name == "MPC_THR_HOVER":
            self.hover_thrust = _clip(float(value), 0.05, 0.95)
        return True

    # --- commands (COMMAND_LONG / COMMAND_INT) ------------------------------------------

    def command(self, t_us: int, cmd: int, p1: float = 0.0, p2: float = 0.0, p3: float = 0.0,
                p4: float = 0.0, p5: float = 0.0, p6: float = 0.0, p7: float = 0.0) -> list[int]:
        """Handle a vehicle command; returns the results of every COMMAND_ACK PX4 would send, in
        order (DO_SET_MODE: two). Texts go to ``self.texts``."""
        if cmd == CMD_DO_SET_MODE:
            return [ACCEPTED, self._do_set_mode(t_us, p1, p2, p3)]  # mavlink receiver, then commander
        if cmd == CMD_COMPONENT_ARM_DISARM:
            if not math.isfinite(p1):
                return [DENIED]
            force = abs(p2 - FORCE_MAGIC) < 0.5
            if p1 > 0.5:
                return [self.arm(t_us, force=force)]
            return [self.disarm(t_us, force=force)]
        if cmd == CMD_NAV_LAND:
            return [self._switch(t_us, AUTO_LAND)]
        if cmd == CMD_NAV_RETURN_TO_LAUNCH:
            return [self._switch(t_us, AUTO_RTL)]
        if cmd == CMD_NAV_TAKEOFF:
            return [self._switch(t_us, AUTO_TAKEOFF)]
        self._count("unsupported_commands")
        return [UNSUPPORTED]

    def _do_set_mode(self, t_us: int, p1: float, p2: float, p3: float) -> int:
        if not _finite(p1, p2, p3) or not (int(p1) & 1):
            return DENIED  # only custom modes (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        nav = MODE_TO_NAV.get((int(p2), int(p3)))
        if nav is None:
            return TEMPORARILY_REJECTED
        return self._switch(t_us, nav)

    def _mode_available(self, t_us: int, nav: int) -> bool:
        if nav in (MANUAL, ALTCTL, POSCTL, POSITION_SLOW, ACRO, STAB, ORBIT):
            return False  # need manual control (RC); the sim has none
        if nav == AUTO_MISSION:
            return False  # no mission uploaded
        if nav == OFFBOARD:
            return self.signal_ok(t_us)
        return True

    def _switch(self, t_us: int, nav: int) -> int:
        """A user mode change (commander's verdict)."""
        # UserModeIntention: disarmed, any mode may be selected (it is checked at arming)
        if self.armed and not self._mode_available(t_us, nav):
            self._text(t_us, CRITICAL, f"Switching to {NAV_STATE_DISPLAY.get(nav, 'mode')} is currently not available")
            return TEMPORARILY_REJECTED
        if not self.armed and nav in (MANUAL, ALTCTL, POSCTL, POSITION_SLOW, ACRO, STAB, ORBIT, AUTO_MISSION):
            self._text(t_us, CRITICAL, f"Switching to {NAV_STATE_DISPLAY.get(nav, 'mode')} is currently not available")
            return TEMPORARILY_REJECTED
        self.user_intent = nav
        if self.failsafe:
            self.failsafe = False
            self.status_changes += 1
        if nav == self.nav_state:
            self._enter_mode(nav, t_us)
        self._set_nav(nav, t_us)
        return ACCEPTED

    def arm(self, t_us: int, force: bool = False) -> int:
        if self.armed:
            return ACCEPTED
        if not force:
            if not self.estimator_ready(t_us):
                self._text(t_us, CRITICAL, "Preflight Fail: heading estimate not stable")
                return TEMPORARILY_REJECTED
            if not self._mode_available(t_us, self.nav_state) or self.nav_state in (AUTO_RTL, AUTO_LAND):
                self._text(t_us, CRITICAL, "Arming denied: Resolve system health failures first")
                return TEMPORARILY_REJECTED
        self.armed = True
        self.armed_since_us = t_us
        self.taken_off_since_arming = False
        self.in_air = not self.plant.on_ground
        self.landed_since_us = t_us
        self.contact_since_us = None
        self.home = (self.plant.x, self.plant.y, self.plant.z if self.plant.on_ground else self.home[2])
        self._reset_controllers()
        self._enter_mode(self.nav_state, t_us)
        self.status_changes += 1
        self._text(t_us, INFO, "Armed by external command")
        return ACCEPTED

    def disarm(self, t_us: int, force: bool = False, reason: str = "external command") -> int:
        if not self.armed:
            return ACCEPTED
        if self.in_air and not force:
            self._text(t_us, CRITICAL, "Disarming denied: not landed")
            return TEMPORARILY_REJECTED
        self._do_disarm(t_us, reason)
        return ACCEPTED

    def _do_disarm(self, t_us: int, reason: str) -> None:
        self.armed = False
        self.in_air = False
        self.landed_state = LANDED_ON_GROUND
        self.status_changes += 1
        self._text(t_us, INFO, f"Disarmed by {reason}")
        if self.failsafe:
            self.failsafe = False
            self._set_nav(self.user_intent, t_us)
        self._reset_controllers()

    def _reset_controllers(self) -> None:
        self._rate_int = [0.0, 0.0, 0.0]
        self._vel_int = [0.0, 0.0, 0.0]

    # --- setpoints (SET_ATTITUDE_TARGET / SET_POSITION_TARGET_LOCAL_NED) -----------------

    def set_attitude_target(self, t_us: int, type_mask: int, q, body_rates=(0.0, 0.0, 0.0),
                            thrust: float = 0.0, thrust_body=None) -> bool:
        """As mavlink_receiver handles SET_ATTITUDE_TARGET. Returns False when ignored."""
        if self.params["MAV_FWDEXTSP"] < 0.5:
            self._count("setpoints_ignored_fwdextsp")
            return False
        att_ignore = bool(type_mask & ATT_IGNORE_ATTITUDE)
        rates_ignored = (type_mask & 7) == 7
        if att_ignore and rates_ignored:
            self._count("setpoints_no_control_flag")
            return False
        prev = self.setpoint if (self.setpoint is not None and self.setpoint.kind == "attitude") else None
        qv = tuple(float(v) for v in q)
        if not att_ignore:
            n = math.sqrt(sum(v * v for v in qv)) if _finite(*qv) else 0.0
            if len(qv) != 4 or not (0.5 < n < 1.5):
                self._count("setpoints_invalid")
                return False
            qv = tuple(v / n for v in qv)
        elif prev is not None:
            qv = prev.q
        else:
            qv = self._att_sp
        if type_mask & ATT_IGNORE_THROTTLE:
            thr = prev.thrust if prev is not None else self._thrust_sp
        elif type_mask & ATT_THRUST_BODY_SET:
            if thrust_body is None or not _finite(*thrust_body):
                self._count("setpoints_invalid")
                return False
            thr = -float(thrust_body[2])
        else:
            if not _finite(thrust):
                self._count("setpoints_invalid")
                return False
            thr = float(thrust)
        thr = _clip(thr, 0.0, 1.0)
        rates = None
        if not rates_ignored:
            r = [float(v) for v in body_rates]
            if not _finite(*r):
                self._count("setpoints_invalid")
                return False
            rates = (0.0 if type_mask & 1 else r[0], 0.0 if type_mask & 2 else r[1], 0.0 if type_mask & 4 else r[2])
        self.setpoint = OffboardSetpoint("attitude", t_us, q=qv, thrust=thr, rates=rates,  # type: ignore[arg-type]
                                         attitude_valid=not att_ignore)
        self.last_signal_us = t_us
        self._count("attitude_setpoints")
        return True

    def set_position_target(self, t_us: int, frame: int, type_mask: int, pos, vel=(0.0, 0.0, 0.0),
                            yaw: float = 0.0, yaw_rate: float = 0.0) -> bool:
        """As mavlink_receiver handles SET_POSITION_TARGET_LOCAL_NED. Returns False when ignored."""
        if self.params["MAV_FWDEXTSP"] < 0.5:
            self._count("setpoints_ignored_fwdextsp")
            return False
        if frame not in (FRAME_LOCAL_NED, FRAME_BODY_NED) or type_mask & POS_FORCE_SET:
            self._count("setpoints_rejected_frame")
            return False
        px, py, pz = (NAN if type_mask & (1 << i) else float(pos[i]) for i in range(3))
        vx, vy, vz = (NAN if type_mask & (1 << (i + 3)) else float(vel[i]) for i in range(3))
        yw = NAN if type_mask & POS_IGNORE_YAW else float(yaw)
        yr = NAN if type_mask & POS_IGNORE_YAW_RATE else float(yaw_rate)
        vals = (px, py, pz, vx, vy, vz, yw, yr)
        if any(math.isinf(v) for v in vals):
            self._count("setpoints_invalid")
            return False
        if all(math.isnan(v) for v in (px, py, pz, vx, vy, vz)):
            self._count("setpoints_no_control_flag")
            return False
        if frame == FRAME_BODY_NED:
            pl = self.plant
            cy, sy = math.cos(pl.euler()[2]), math.sin(pl.euler()[2])
            if not (math.isnan(px) or math.isnan(py)):
                px, py = pl.x + cy * px - sy * py, pl.y + sy * px + cy * py
            if not math.isnan(pz):
                pz = pl.z + pz
            if not (math.isnan(vx) or math.isnan(vy)):
                vx, vy = cy * vx - sy * vy, sy * vx + cy * vy
        self.setpoint = OffboardSetpoint("position", t_us, pos=(px, py, pz), vel=(vx, vy, vz), yaw=yw, yaw_rate=yr)
        self.last_signal_us = t_us
        self._count("position_setpoints")
        return True

    # --- commander tick (position_hz) ---------------------------------------------------

    def update_commander(self, t_us: int) -> None:
        pl = self.plant
        prm = self.params
        # offboard loss failsafe
        if self.armed and self.nav_state == OFFBOARD and not self.failsafe and not self.signal_ok(t_us):
            self.failsafe = True
            self.status_changes += 1
            self._text(t_us, CRITICAL, "Failsafe activated")
            self._failsafe_action(t_us)
        # land detector (only meaningful when armed)
        if self.armed:
            height = self.home[2] - pl.z
            if not self.in_air:
                if not pl.on_ground and height > self.p.takeoff_height_m:
                    self.in_air = True
                    self.taken_off_since_arming = True
                    self.landed_since_us = None
                    self.contact_since_us = None
                    self.landed_state = LANDED_IN_AIR
                    self.status_changes += 1
                    self._text(t_us, INFO, "Takeoff detected")
            else:
                if pl.on_ground:
                    if self.contact_since_us is None:
                        self.contact_since_us = t_us
                    elif t_us - self.contact_since_us >= self.p.land_detect_s * 1e6:
                        self.in_air = False
                        self.landed_since_us = t_us
                        self.landed_state = LANDED_ON_GROUND
                        self.status_changes += 1
                        self._text(t_us, INFO, "Landing detected")
                else:
                    self.contact_since_us = None
                    ls = LANDED_LANDING if self.nav_state in (AUTO_LAND, DESCEND) or (
                        self.nav_state == AUTO_RTL and self._rtl_phase == "land") else LANDED_IN_AIR
                    if ls != self.landed_state:
                        self.landed_state = ls
                        self.status_changes += 1
            # auto-disarm
            if not self.in_air and self.landed_since_us is not None:
                if self.taken_off_since_arming:
                    delay = prm["COM_DISARM_LAND"]
                    if delay > 0 and t_us - self.landed_since_us >= delay * 1e6:
                        self._do_disarm(t_us, "landing")
                else:
                    delay = prm["COM_DISARM_PRFLT"]
                    if delay > 0 and t_us - self.armed_since_us >= delay * 1e6:
                        self._do_disarm(t_us, "auto preflight disarming")
        # navigator transitions
        if (self.armed and self.nav_state == AUTO_TAKEOFF
                and self.home[2] - pl.z >= prm["MIS_TAKEOFF_ALT"] - 0.1):
            self.user_intent = AUTO_LOITER
            self._set_nav(AUTO_LOITER, t_us)

    def _failsafe_action(self, t_us: int) -> None:
        act = int(self.params["COM_OBL_RC_ACT"])
        nav = None
        if act in (0, 1, 2):  # Position / Altitude / Manual need RC: there is none -> NAV_RCL_ACT
            rcl = int(self.params["NAV_RCL_ACT"])
            nav = {0: AUTO_LOITER, 1: AUTO_LOITER, 2: AUTO_RTL, 3: AUTO_LAND, 5: TERMINATION}.get(rcl)
            if rcl == 6:
                nav = "disarm"  # type: ignore[assignment]
            if nav is None:
                nav = AUTO_LOITER
        else:
            nav = {3: AUTO_RTL, 4: AUTO_LAND, 5: AUTO_LOITER, 6: TERMINATION}.get(act, AUTO_LOITER)
            if act == 7:
                nav = "disarm"  # type: ignore[assignment]
        if nav == "disarm":
            self._do_disarm(t_us, "failsafe")
            return
        self._set_nav(nav, t_us)  # type: ignore[arg-type]

    # --- position control (position_hz) -------------------------------------------------

    def update_position(self, t_us: int, dt: float) -> None:
        """Navigator + position controller: sets the attitude and thrust setpoints."""
        pl = self.plant
        prm = self.params
        if not self.armed or self.nav_state == TERMINATION:
            self._att_sp = (pl.qw, 0.0, 0.0, pl.qz)
            self._thrust_sp = 0.0
            self._rates_ff = None
            return
        nav = self.nav_state
        sp = self.setpoint
        if nav == OFFBOARD and sp is not None and sp.kind == "attitude":
            self._att_sp = sp.q if sp.attitude_valid else self._att_sp
            self._thrust_sp = sp.thrust
            self._rates_ff = sp.rates
            self._vel_int = [0.0, 0.0, 0.0]
            return
        self._rates_ff = None
        hp = self._hold_pos or (pl.x, pl.y, pl.z)
        pos = [hp[0], hp[1], hp[2]]
        vel_ff = [0.0, 0.0, 0.0]
        yaw = self._hold_yaw
        vmax_xy = prm["MPC_XY_CRUISE"]
        vmax_up, vmax_dn = prm["MPC_Z_VEL_MAX_UP"], prm["MPC_Z_VEL_MAX_DN"]
        idle = False
        if nav == OFFBOARD and sp is not None:
            vmax_xy = prm["MPC_XY_VEL_MAX"]
            pos = list(sp.pos)
            vel_ff = [0.0 if math.isnan(v) else v for v in sp.vel]
            for i in range(3):
                if math.isnan(pos[i]) and math.isnan(sp.vel[i]):
                    pos[i] = hp[i]  # neither given: hold
            if not math.isnan(sp.yaw):
                yaw = sp.yaw
            elif not math.isnan(sp.yaw_rate):
                yaw = self._hold_yaw = self._hold_yaw + sp.yaw_rate * dt
        elif nav == OFFBOARD:
            pass  # offboard without a setpoint yet: hold
        elif nav == AUTO_LOITER:
            idle = not self.in_air
        elif nav == AUTO_TAKEOFF:
            pos = [hp[0], hp[1], self.home[2] - prm["MIS_TAKEOFF_ALT"]]
        elif nav in (AUTO_LAND, DESCEND):
            lx, ly = self._land_xy or (pl.x, pl.y)
            pos = [lx, ly, NAN]
            vel_ff[2] = self._land_speed()
            idle = not self.in_air
        elif nav == AUTO_RTL:
            pos, vel_ff, idle = self._rtl(t_us, pos, vel_ff)
        if idle:
            self._att_sp = (pl.qw, 0.0, 0.0, pl.qz)
            self._thrust_sp = 0.0
            self._vel_int = [0.0, 0.0, 0.0]
            return
        self._position_control(pos, vel_ff, yaw, dt, vmax_xy, vmax_up, vmax_dn)

    def _land_speed(self) -> float:
        prm = self.params
        h = self.home[2] - self.plant.z
        return prm["MPC_LAND_SPEED"] if h < prm["MPC_LAND_ALT1"] else prm["MPC_Z_VEL_MAX_DN"]

    def _rtl(self, t_us: int, pos: list, vel_ff: list) -> tuple[list, list, bool]:
        pl = self.plant
        prm = self.params
        hx, hy, hz = self.home
        ph = self._rtl_phase
        if ph == "climb":
            pos = [pos[0], pos[1], hz - self._rtl_alt]
            if hz - pl.z >= self._rtl_alt - 0.3:
                ph = "return"
        elif ph == "return":
            pos = [hx, hy, hz - self._rtl_alt]
            if math.hypot(pl.x - hx, pl.y - hy) < 0.5:
                ph = "descend"
        elif ph == "descend":
            target = min(self._rtl_alt, prm["RTL_DESCEND_ALT"])
            pos = [hx, hy, hz - target]
            if hz - pl.z <= target + 0.3:
                ph = "loiter"
        elif ph == "loiter":
            pos = [hx, hy, pl.z if self._hold_pos is None else pos[2]]
            if t_us - self._rtl_phase_since >= prm["RTL_LAND_DELAY"] * 1e6:
                ph = "land"
        if ph == "land":
            pos = [hx, hy, NAN]
            vel_ff = [0.0, 0.0, self._land_speed()]
        if ph != self._rtl_phase:
            self._rtl_phase = ph
            self._rtl_phase_since = t_us
            self._hold_pos = (pl.x, pl.y, pl.z)
            if ph == "land":
                self.status_changes += 1
        return pos, vel_ff, ph == "land" and not self.in_air

    def _position_control(self, pos, vel_ff, yaw: float, dt: float, vmax_xy: float, vmax_up: float,
                          vmax_dn: float) -> None:
        """PX4 PositionControl: P position -> velocity, PID velocity -> acceleration -> thrust."""
        pl = self.plant
        prm = self.params
        g = self.p.gravity_m_s2
        cur = (pl.x, pl.y, pl.z)
        kp = (prm["MPC_XY_P"], prm["MPC_XY_P"], prm["MPC_Z_P"])
        vsp = [0.0, 0.0, 0.0]
        for i in range(3):
            vsp[i] = vel_ff[i] + (0.0 if math.isnan(pos[i]) else kp[i] * (pos[i] - cur[i]))
        nxy = math.hypot(vsp[0], vsp[1])
        if nxy > vmax_xy:
            vsp[0] *= vmax_xy / nxy
            vsp[1] *= vmax_xy / nxy
        vsp[2] = _clip(vsp[2], -vmax_up, vmax_dn)
        vel = (pl.vx, pl.vy, pl.vz)
        acc = (pl.ax, pl.ay, pl.az)
        kvp = (prm["MPC_XY_VEL_P_ACC"], prm["MPC_XY_VEL_P_ACC"], prm["MPC_Z_VEL_P_ACC"])
        kvi = (prm["MPC_XY_VEL_I_ACC"], prm["MPC_XY_VEL_I_ACC"], prm["MPC_Z_VEL_I_ACC"])
        kvd = (prm["MPC_XY_VEL_D_ACC"], prm["MPC_XY_VEL_D_ACC"], prm["MPC_Z_VEL_D_ACC"])
        vi = self._vel_int
        a_sp = [0.0, 0.0, 0.0]
        err = [0.0, 0.0, 0.0]
        for i in range(3):
            err[i] = vsp[i] - vel[i]
            a_sp[i] = kvp[i] * err[i] + vi[i] - kvd[i] * acc[i]
        # acceleration -> thrust (PX4 _accelerationControl)
        ht = self.hover_thrust
        bz = (-a_sp[0], -a_sp[1], g)
        n = math.sqrt(bz[0] ** 2 + bz[1] ** 2 + bz[2] ** 2)
        bz = (bz[0] / n, bz[1] / n, bz[2] / n)
        tilt_max = math.radians(prm["MPC_TILTMAX_AIR"])
        if bz[2] < math.cos(tilt_max):
            h = math.hypot(bz[0], bz[1])
            s = math.sin(tilt_max) / h
            bz = (bz[0] * s, bz[1] * s, math.cos(tilt_max))
        collective = (a_sp[2] * (ht / g) - ht) / bz[2]
        thr_min, thr_max = prm["MPC_THR_MIN"], prm["MPC_THR_MAX"]
        collective = min(collective, -thr_min)
        sat = False
        if collective < -thr_max:
            collective = -thr_max
            sat = True
        thr_vec = (bz[0] * collective, bz[1] * collective, bz[2] * collective)  # NED, up negative
        # integrators with anti-windup (stop integrating z into the saturation)
        for i in range(3):
            if i == 2 and ((sat and err[2] < 0) or (collective >= -thr_min and err[2] > 0)):
                continue
            vi[i] = _clip(vi[i] + kvi[i] * err[i] * dt, -g, g)
        self._att_sp = _thrust_to_attitude(thr_vec, yaw)
        self._thrust_sp = math.sqrt(thr_vec[0] ** 2 + thr_vec[1] ** 2 + thr_vec[2] ** 2)

    # --- attitude + rate control + mixer (control_hz) -----------------------------------

    def update_attitude(self, dt: float) -> None:
        pl = self.plant
        if not self.armed:
            pl.set_motors(0.0, 0.0, 0.0, 0.0)
            self._rate_int[0] = self._rate_int[1] = self._rate_int[2] = 0.0
            return
        prm = self.params
        qw, qx, qy, qz = pl.qw, pl.qx, pl.qy, pl.qz
        dw, dx, dy, dz = self._att_sp
        # qe = q^-1 (x) qd
        ew = qw * dw + qx * dx + qy * dy + qz * dz
        ex = qw * dx - qx * dw - qy * dz + qz * dy
        ey = qw * dy + qx * dz - qy * dw - qz * dx
        ez = qw * dz - qx * dy + qy * dx - qz * dw
        if ew < 0.0:
            ex, ey, ez = -ex, -ey, -ez
        rr = 2.0 * prm["MC_ROLL_P"] * ex
        rp = 2.0 * prm["MC_PITCH_P"] * ey
        ry = 2.0 * prm["MC_YAW_P"] * ez
        ff = self._rates_ff
        if ff is not None:
            rr += ff[0]
            rp += ff[1]
            ry += ff[2]
        d2r = math.pi / 180.0
        lr, lp, ly = prm["MC_ROLLRATE_MAX"] * d2r, prm["MC_PITCHRATE_MAX"] * d2r, prm["MC_YAWRATE_MAX"] * d2r
        rr = _clip(rr, -lr, lr)
        rp = _clip(rp, -lp, lp)
        ry = _clip(ry, -ly, ly)
        self.rate_sp = (rr, rp, ry)
        # rate PID (PX4 RateControl): P on error, I with limit, D on measured angular acceleration
        wx, wy, wz = pl.wx, pl.wy, pl.wz
        pwx, pwy, _pwz = self._prev_rates
        self._prev_rates = (wx, wy, wz)
        e0, e1, e2 = rr - wx, rp - wy, ry - wz
        ri = self._rate_int
        tr = prm["MC_ROLLRATE_P"] * e0 + ri[0] - prm["MC_ROLLRATE_D"] * (wx - pwx) / dt
        tp = prm["MC_PITCHRATE_P"] * e1 + ri[1] - prm["MC_PITCHRATE_D"] * (wy - pwy) / dt
        ty = prm["MC_YAWRATE_P"] * e2 + ri[2]
        thrust = _clip(self._thrust_sp, 0.0, 1.0)
        if self.in_air:
            ri[0] = _clip(ri[0] + prm["MC_ROLLRATE_I"] * e0 * dt, -0.3, 0.3)
            ri[1] = _clip(ri[1] + prm["MC_PITCHRATE_I"] * e1 * dt, -0.3, 0.3)
            ri[2] = _clip(ri[2] + prm["MC_YAWRATE_I"] * e2 * dt, -0.3, 0.3)
        self.torque_sp = (tr, tp, ty)
        u = mix(thrust, tr, tp, ty)
        pl.set_motors(*u)


# mixer: PX4 quad-X motor order; normalised torque 1 moves each motor by MIX_RP (roll/pitch) or
# MIX_Y (yaw), as PX4's control allocation normalisation does
MIX_RP = 0.707
MIX_Y = 1.0


def mix(thrust: float, roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Collective + torques -> motor commands 0..1. Saturation priority (PX4 without airmode):
    roll/pitch first (thrust is lowered at the top, roll/pitch scaled at the bottom), then yaw
    in whatever headroom is left."""
    r, p = roll * MIX_RP, pitch * MIX_RP
    # roll coefficients (-1, +1, +1, -1), pitch (+1, -1, +1, -1), yaw (+1, +1, -1, -1)
    a0, a1, a2, a3 = -r + p, r - p, r + p, -r - p
    hi = max(a0, a1, a2, a3)
    lo = min(a0, a1, a2, a3)
    t = thrust
    if hi - lo > 1.0:
        k = 1.0 / (hi - lo)
        a0, a1, a2, a3, hi, lo = a0 * k, a1 * k, a2 * k, a3 * k, hi * k, lo * k
    if t + hi > 1.0:
        t = 1.0 - hi
    if t + lo < 0.0:  # only when thrust is low: scale roll/pitch down instead of adding thrust
        t = max(t, 0.0)
        k = t / -lo
        a0, a1, a2, a3 = a0 * k, a1 * k, a2 * k, a3 * k
    u0, u1, u2, u3 = t + a0, t + a1, t + a2, t + a3
    y = yaw * MIX_Y
    if y > 0.0:
        y = min(y, 1.0 - u0, 1.0 - u1, u2, u3)
        y = max(y, 0.0)
    elif y < 0.0:
        y = max(y, -u0, -u1, u2 - 1.0, u3 - 1.0)
        y = min(y, 0.0)
    return (u0 + y, u1 + y, u2 - y, u3 - y)


def _thrust_to_attitude(thr_ned, yaw: float) -> tuple[float, float, float, float]:
    """PX4 ControlMath::bodyzToAttitude: body z along -thrust, heading from yaw."""
    tx, ty, tz = thr_ned
    n = math.sqrt(tx * tx + ty * ty + tz * tz)
    if n < 1e-6:
        zx, zy, zz = 0.0, 0.0, 1.0
    else:
        zx, zy, zz = -tx / n, -ty / n, -tz / n
    # y_C = (-sin yaw, cos yaw, 0); body_x = y_C x body_z
    ycx, ycy = -math.sin(yaw), math.cos(yaw)
    bx = (ycy * zz, -ycx * zz, ycx * zy - ycy * zx)
    if zz < 0.0:
        bx = (-bx[0], -bx[1], -bx[2])
    nb = math.sqrt(bx[0] ** 2 + bx[1] ** 2 + bx[2] ** 2)
    bx = (0.0, 0.0, 1.0) if nb < 1e-06 else (bx[0] / nb, bx[1] / nb, bx[2] / nb)
    # body_y = body_z x body_x
    by = (zy * bx[2] - zz * bx[1], zz * bx[0] - zx * bx[2], zx * bx[1] - zy * bx[0])
    return _dcm_to_quat(bx, by, (zx, zy, zz))


def _dcm_to_quat(c0, c1, c2) -> tuple[float, float, float, float]:
    """Quaternion from a rotation matrix given by its columns (body axes in NED)."""
    r00, r10, r20 = c0
    r01, r11, r21 = c1
    r02, r12, r22 = c2
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 > r11 and r00 > r22:
        s = math.sqrt(1.0 + r00 - r11 - r22) * 2.0
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 > r22:
        s = math.sqrt(1.0 + r11 - r00 - r22) * 2.0
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = math.sqrt(1.0 + r22 - r00 - r11) * 2.0
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    if q[0] < 0.0:
        q = (-q[0], -q[1], -q[2], -q[3])
    return q
