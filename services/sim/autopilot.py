"""The emulated PX4: commander (arming, modes, offboard signal, failsafe, auto-disarm) and a small
navigator (Hold, Takeoff, Land, Return) here, around PX4's other modules each in its own file:
the land detector (land_detector.py), the position controller (position_control.py), the
attitude and rate controllers (attitude_control.py) and the control allocation (mixer.py). Pure:
no I/O, no clock; every entry point takes the sim time ``t_us``.

The rules follow PX4's sources (v1.17 development line; the files are named where each rule is)
and what real PX4 SITL does at the MAVLink link. Mode numbers, names and custom_mode packing come
from ``services.px4_modes``, MAVLink constants from ``services.px4_mavlink``: no PX4 table is
redefined here. Both the batch API and
the MAVLink shell drive this same object.

Commander rules (src/modules/commander: Commander.cpp, UserModeIntention.cpp,
ModeUtil/mode_requirements.cpp, HealthAndArmingChecks/checks/modeCheck.cpp):
- disarmed, any mode may be selected (it is checked at arming); armed, only a mode that can run
  now ("Switching to <mode> is currently not available", printed for commands from component
  190 only and at most once a second); nothing leaves Termination;
- arming runs the checks for every external command, the force magic (21196) included: the
  first seconds after boot "Preflight Fail: heading estimate not stable"; a mode that cannot run
  (no RC for the manual modes, no mission, no offboard signal, no external mode registered) or
  that prevents arming (Return, Land, Descend, ...) "Arming denied: Resolve system health
  failures first" (PX4 names the failing check, e.g. "No manual control input", only in an
  EVENT, not in a STATUSTEXT);
- on disarm the mode returns to the last selected one that does not prevent arming.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from services import px4_mavlink as mav
from services import px4_modes as pm
from services.sim.attitude_control import AttitudeRateControl
from services.sim.control_math import clip as _clip
from services.sim.control_math import level as _level
from services.sim.dynamics import Plant
from services.sim.land_detector import LandDetectorInput, MulticopterLandDetector
from services.sim.params import SimParams
from services.sim.position_control import PositionControl

NAN = float("nan")

# nav_states used by the controllers below (numbers from services.px4_modes)
AUTO_MISSION, AUTO_LOITER, AUTO_RTL = pm.NAV_AUTO_MISSION, pm.NAV_AUTO_LOITER, pm.NAV_AUTO_RTL
DESCEND, TERMINATION, OFFBOARD = pm.NAV_DESCEND, pm.NAV_TERMINATION, pm.NAV_OFFBOARD
AUTO_TAKEOFF, AUTO_LAND, AUTO_PRECLAND = pm.NAV_AUTO_TAKEOFF, pm.NAV_AUTO_LAND, pm.NAV_AUTO_PRECLAND

# Commander::printRejectMode: DO_SET_MODE refusals are printed only for MAV_COMP_ID_MISSIONPLANNER
# sources, and at most once a second
REJECT_TEXT_COMPONENT = mav.MAV_COMP_ID_MISSIONPLANNER
REJECT_TEXT_INTERVAL_US = 1_000_000

# vehicle_control_mode flags per nav_state (src/modules/commander/ModeUtil/control_mode.cpp) as
# HEARTBEAT.base_mode reports them (src/modules/mavlink/streams/HEARTBEAT.hpp)
_AUTO_ENABLED = frozenset({pm.NAV_AUTO_RTL, pm.NAV_AUTO_LAND, pm.NAV_AUTO_PRECLAND, pm.NAV_AUTO_MISSION,
                           pm.NAV_AUTO_LOITER, pm.NAV_AUTO_TAKEOFF, pm.NAV_AUTO_VTOL_TAKEOFF, pm.NAV_DESCEND})
_MANUAL_ENABLED = frozenset({pm.NAV_MANUAL, pm.NAV_STAB, pm.NAV_ALTCTL, pm.NAV_ALTITUDE_CRUISE, pm.NAV_POSCTL,
                             pm.NAV_POSITION_SLOW, pm.NAV_ACRO})
_ATTITUDE_ENABLED = (_AUTO_ENABLED | _MANUAL_ENABLED | {pm.NAV_AUTO_FOLLOW_TARGET, pm.NAV_ORBIT}) - {pm.NAV_ACRO}


def custom_mode_of(nav_state: int) -> int:
    """HEARTBEAT.custom_mode of a nav_state (PX4's get_px4_custom_mode)."""
    main, sub = pm.NAV_STATE_TO_MODE.get(nav_state, (0, 0))
    return pm.pack_custom_mode(main, sub)


def base_mode_of(nav_state: int, armed: bool, offboard_attitude: bool = True) -> int:
    """HEARTBEAT.base_mode as PX4 builds it (observed: Hold 0x1d, armed Offboard 0x91). In OFFBOARD
    the attitude controller (STABILIZE bit) runs unless the last setpoint was body rates only."""
    b = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    if nav_state in _MANUAL_ENABLED:
        b |= mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if nav_state in _ATTITUDE_ENABLED or (nav_state == OFFBOARD and offboard_attitude):
        b |= mav.MAV_MODE_FLAG_STABILIZE_ENABLED
    if nav_state in _AUTO_ENABLED:
        b |= mav.MAV_MODE_FLAG_AUTO_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED | mav.MAV_MODE_FLAG_GUIDED_ENABLED
    return b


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


class Autopilot:
    """The emulated PX4 commander + controllers for one vehicle."""

    def __init__(self, p: SimParams, plant: Plant) -> None:
        self.p = p
        self.plant = plant
        self.params: dict[str, float] = dict(p.px4)
        self.nav_state = AUTO_LOITER
        self.user_intent = AUTO_LOITER
        self.nav_after_disarm = AUTO_LOITER  # UserModeIntention::_nav_state_after_disarming
        self.armed = False
        self.failsafe = False
        self.in_air = False
        self.landed_state = mav.MAV_LANDED_STATE_ON_GROUND
        self.taken_off_since_arming = False
        self.armed_since_us = 0
        self.landed_since_us: int | None = None
        # PX4's MulticopterLandDetector (land_detector.py)
        self.land_detector = MulticopterLandDetector(self.params)
        self._vz_sp = NAN  # the position controller's vertical velocity setpoint (in_descend)
        self._hte_valid_since_us: int | None = None  # hover thrust estimate valid (position control in air)
        # PX4's estimate (EKF2): what its controllers and land detector act on (set_estimate)
        self.ex, self.ey, self.ez = plant.x, plant.y, plant.z
        self.evx = self.evy = self.evz = 0.0
        self.eq = (plant.qw, plant.qx, plant.qy, plant.qz)
        # PX4's controllers: mc_pos_control (position_control.py), mc_att_control + mc_rate_control
        # and the control allocator (attitude_control.py, mixer.py)
        self.pos_ctrl = PositionControl(self.params, p.gravity_m_s2)
        self.att_ctrl = AttitudeRateControl(self.params)
        self.last_signal_us: int | None = None  # last setpoint that refreshed the offboard signal
        self.offboard_attitude = False  # the last offboard_control_mode runs the attitude controller
        self.setpoint: OffboardSetpoint | None = None
        self.texts: list[tuple[int, int, str]] = []  # outbox: (t_us, severity, text)
        self.counters: dict[str, int] = {}
        self.home = (plant.x, plant.y, plant.z)
        self.status_changes = 0  # increments on every externally visible state change
        self.hover_thrust = p.hover_thrust()  # PX4's hover thrust estimate (converged)
        self._last_reject_text_us: int | None = None
        # controller state
        self._att_sp = (1.0, 0.0, 0.0, 0.0)
        self._thrust_sp = 0.0
        self._yaw_ff = NAN
        self._rates_direct: tuple[float, float, float] | None = None  # offboard body-rate setpoint
        self._hold_pos: tuple[float, float, float] | None = None
        self._hold_yaw = 0.0
        self._rtl_phase = ""
        self._rtl_alt = 0.0
        self._rtl_phase_since = 0
        self._land_xy: tuple[float, float] | None = None

    # --- PX4's estimate -----------------------------------------------------------------

    def set_estimate(self, local_position, q_wxyz) -> None:
        """The estimate PX4's controllers use: local position (x, y, z, vx, vy, vz NED) and attitude."""
        self.ex, self.ey, self.ez, self.evx, self.evy, self.evz = local_position
        self.eq = q_wxyz

    def _est_yaw(self) -> float:
        qw, qx, qy, qz = self.eq
        return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))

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
        self._hold_pos = (self.ex, self.ey, self.ez)
        self._hold_yaw = self._est_yaw()
        self._land_xy = (self.ex, self.ey)
        if nav == AUTO_RTL:
            self._rtl_phase = "climb"
            self._rtl_phase_since = t_us
            h = self.home[2] - self.ez
            d = math.hypot(self.ex - self.home[0], self.ey - self.home[1])
            ret = self.params["RTL_RETURN_ALT"]
            cone = self.params["RTL_CONE_ANG"]
            if 0.0 < cone < 90.0:
                ret = min(ret, max(d / math.tan(math.radians(cone)), 2.0))
            self._rtl_alt = max(h, ret)

    @property
    def nav_state_name(self) -> str:
        return pm.nav_state_name(self.nav_state)

    @property
    def custom_mode(self) -> int:
        return custom_mode_of(self.nav_state)

    @property
    def base_mode(self) -> int:
        return base_mode_of(self.nav_state, self.armed, self.offboard_attitude)

    @property
    def system_status(self) -> int:
        """HEARTBEAT.system_status as PX4's HEARTBEAT stream sets it."""
        if self.nav_state == TERMINATION:
            return mav.MAV_STATE_FLIGHT_TERMINATION
        if self.armed:
            return mav.MAV_STATE_CRITICAL if self.failsafe else mav.MAV_STATE_ACTIVE
        return mav.MAV_STATE_STANDBY

    def signal_ok(self, t_us: int) -> bool:
        """The offboard signal: a setpoint with a control flag younger than COM_OF_LOSS_T."""
        return self.last_signal_us is not None and (t_us - self.last_signal_us) <= self.params["COM_OF_LOSS_T"] * 1e6

    def estimator_ready(self, t_us: int) -> bool:
        return t_us >= self.p.boot_arming_delay_s * 1e6

    def can_run(self, nav: int, t_us: int) -> bool:
        """HealthAndArmingChecks::canRun: the mode's requirements hold now. The sim has no RC
        (COM_RC_IN_MODE 4), no mission and no registered external mode."""
        if nav in pm.MODES_NEED_MANUAL_CONTROL or nav in pm.NAV_EXTERNAL_MODES:
            return False
        if nav == AUTO_MISSION:
            return False
        if nav == OFFBOARD:
            return self.signal_ok(t_us)
        return nav in pm.NAV_STATE_NAMES

    def can_arm(self, nav: int, t_us: int) -> bool:
        """HealthAndArmingChecks::canArm(nav_state)."""
        return self.estimator_ready(t_us) and nav not in pm.MODES_PREVENT_ARMING and self.can_run(nav, t_us)

    def prearm_ok(self, t_us: int) -> bool:
        """What PX4 reports in SYS_STATUS' MAV_SYS_STATUS_PREARM_CHECK health bit: arming would
        pass its checks now in the current mode."""
        return self.can_arm(self.nav_state, t_us)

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
                p4: float = 0.0, p5: float = 0.0, p6: float = 0.0, p7: float = 0.0,
                source_component: int = REJECT_TEXT_COMPONENT) -> list[int]:
        """Handle a vehicle command from outside (MAVLink or the batch API); returns the results
        of every COMMAND_ACK PX4 would send, in order (DO_SET_MODE: two). Texts go to
        ``self.texts``."""
        if cmd == mav.MAV_CMD_DO_SET_MODE:  # mavlink receiver's ACCEPTED, then the commander's verdict
            return [mav.MAV_RESULT_ACCEPTED, self._do_set_mode(t_us, p1, p2, p3, source_component)]
        if cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            action = round(p1) if math.isfinite(p1) else None
            if action not in (0, 1):
                self._text(t_us, mav.MAV_SEVERITY_CRITICAL, f"Unsupported ARM_DISARM param: {p1:.3f}")
                return [mav.MAV_RESULT_UNSUPPORTED]
            forced = math.isfinite(p2) and round(p2) == round(mav.ARM_FORCE_MAGIC)
            if action == 1:
                return [self.arm(t_us)]  # external: the checks run even when forced
            return [self.disarm(t_us, force=forced)]
        if cmd == mav.MAV_CMD_NAV_LAND:
            return [self._switch(t_us, AUTO_LAND, "Landing at current position")]
        if cmd == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return [self._switch(t_us, AUTO_RTL, "Returning to launch")]
        if cmd == mav.MAV_CMD_NAV_TAKEOFF:
            return [self._switch(t_us, AUTO_TAKEOFF)]
        self._count("unsupported_commands")
        return [mav.MAV_RESULT_UNSUPPORTED]

    def _do_set_mode(self, t_us: int, p1: float, p2: float, p3: float, source_component: int) -> int:
        if not _finite(p1, p2, p3):
            return mav.MAV_RESULT_DENIED
        nav = pm.set_mode_target(int(p1) & 0xFF, int(p2) & 0xFF, int(p3) & 0xFF)
        if nav == pm.SET_MODE_IGNORED:
            return mav.MAV_RESULT_ACCEPTED  # a main mode the commander does not handle: no change
        if nav == pm.SET_MODE_UNSUPPORTED:
            self._text(t_us, mav.MAV_SEVERITY_CRITICAL, "Unsupported auto mode")
            return mav.MAV_RESULT_TEMPORARILY_REJECTED
        return self._switch(t_us, nav, print_reject=source_component == REJECT_TEXT_COMPONENT)

    def _switch(self, t_us: int, nav: int, accepted_text: str = "", print_reject: bool = True) -> int:
        """A user mode change (UserModeIntention::change and the commander's verdict)."""
        allowed = not self.armed or self.can_run(nav, t_us)  # always allowed while disarmed
        allowed = allowed and self.nav_state != TERMINATION  # never out of Termination
        if not allowed:
            if print_reject:
                self._reject_text(t_us, nav)
            return mav.MAV_RESULT_TEMPORARILY_REJECTED
        self._user_mode(t_us, nav)
        if accepted_text:
            self._text(t_us, mav.MAV_SEVERITY_INFO, accepted_text)
        return mav.MAV_RESULT_ACCEPTED

    def _reject_text(self, t_us: int, nav: int) -> None:
        last = self._last_reject_text_us
        if last is not None and t_us - last <= REJECT_TEXT_INTERVAL_US:
            return
        self._last_reject_text_us = t_us
        name = pm.NAV_STATE_DISPLAY_NAMES.get(nav, f"{nav}: unknown")
        self._text(t_us, mav.MAV_SEVERITY_CRITICAL, f"Switching to {name} is currently not available")

    def _user_mode(self, t_us: int, nav: int) -> None:
        self.user_intent = nav
        if nav not in pm.MODES_PREVENT_ARMING or nav == TERMINATION:
            self.nav_after_disarm = nav
        if self.failsafe:
            self.failsafe = False
            self.status_changes += 1
        if nav == self.nav_state:
            self._enter_mode(nav, t_us)
        self._set_nav(nav, t_us)

    def arm(self, t_us: int, run_checks: bool = True) -> int:
        if self.armed:
            return mav.MAV_RESULT_ACCEPTED
        if run_checks:
            if not self.estimator_ready(t_us):
                self._text(t_us, mav.MAV_SEVERITY_CRITICAL, "Preflight Fail: heading estimate not stable")
                return mav.MAV_RESULT_TEMPORARILY_REJECTED
            if not self.can_arm(self.nav_state, t_us):
                self._text(t_us, mav.MAV_SEVERITY_CRITICAL, "Arming denied: Resolve system health failures first")
                return mav.MAV_RESULT_TEMPORARILY_REJECTED
        self.armed = True
        self.armed_since_us = t_us
        self.taken_off_since_arming = False
        self.in_air = not self.plant.on_ground
        self.landed_since_us = t_us
        self.land_detector.restart(t_us, landed=not self.in_air)
        # PX4's home: the estimate where it armed
        self.home = (self.ex, self.ey, self.ez if self.plant.on_ground else self.home[2])
        self._reset_controllers()
        self._enter_mode(self.nav_state, t_us)
        self.status_changes += 1
        self._text(t_us, mav.MAV_SEVERITY_INFO, "Armed by external command")
        return mav.MAV_RESULT_ACCEPTED

    def disarm(self, t_us: int, force: bool = False, reason: str = "external command") -> int:
        if not self.armed:
            return mav.MAV_RESULT_ACCEPTED
        # Commander: disarm needs the land detector's landed or maybe_landed
        if self.in_air and not self.maybe_landed and not force:
            self._text(t_us, mav.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return mav.MAV_RESULT_TEMPORARILY_REJECTED
        self._do_disarm(t_us, reason)
        return mav.MAV_RESULT_ACCEPTED

    def _do_disarm(self, t_us: int, reason: str) -> None:
        self.armed = False
        self.in_air = False
        self.land_detector.force_landed()
        self.landed_state = mav.MAV_LANDED_STATE_ON_GROUND
        self.status_changes += 1
        self._text(t_us, mav.MAV_SEVERITY_INFO, f"Disarmed by {reason}")
        # UserModeIntention::onDisarm: back to the last mode that does not prevent arming
        # (a failsafe Termination stays)
        self.failsafe = False
        if self.nav_state != TERMINATION:
            self.user_intent = self.nav_after_disarm
            self._set_nav(self.user_intent, t_us)
        self._reset_controllers()

    def _reset_controllers(self) -> None:
        self.att_ctrl.reset()
        self.pos_ctrl.reset()

    @property
    def rate_sp(self) -> tuple[float, float, float]:
        return self.att_ctrl.rate_sp

    @property
    def torque_sp(self) -> tuple[float, float, float]:
        return self.att_ctrl.torque_sp

    # --- setpoints (SET_ATTITUDE_TARGET / SET_POSITION_TARGET_LOCAL_NED) -----------------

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

    # --- commander tick (position_hz) ---------------------------------------------------

    def update_commander(self, t_us: int) -> None:
        prm = self.params
        # offboard loss failsafe
        if self.armed and self.nav_state == OFFBOARD and not self.failsafe and not self.signal_ok(t_us):
            self.failsafe = True
            self.status_changes += 1
            self._text(t_us, mav.MAV_SEVERITY_CRITICAL, "Failsafe activated")
            self._failsafe_action(t_us)
        # land detector (only meaningful when armed)
        if self.armed:
            self._land_detector(t_us)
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
        # navigator transitions: a finished takeoff switches to Hold
        if (self.armed and self.nav_state == AUTO_TAKEOFF
                and self.home[2] - self.ez >= prm["MIS_TAKEOFF_ALT"] - 0.1):
            self._user_mode(t_us, AUTO_LOITER)

    def _land_detector(self, t_us: int) -> None:
        """PX4's MulticopterLandDetector on PX4's own estimate and thrust setpoint: ground contact
        (low thrust, no vertical / horizontal movement, commanded descent in position control)
        -> maybe landed (minimal thrust, no rotation) -> landed, each stage held LNDMC_TRIG_TIME/3.
        Not landed means in air ("Takeoff detected"); landed means on ground ("Landing detected")."""
        prm = self.params
        hte_valid = (prm["MPC_USE_HTE"] >= 1 and self._hte_valid_since_us is not None
                     and t_us - self._hte_valid_since_us >= 1_000_000)
        gf = self.att_ctrl.gyro_f
        landed = self.land_detector.update(LandDetectorInput(
            t_us=t_us, thrust_sp=self._thrust_sp, hover_thrust=self.hover_thrust, hover_estimate_valid=hte_valid,
            vz_ned_m_s=self.evz, vxy_m_s=math.hypot(self.evx, self.evy), vz_sp_ned_m_s=self._vz_sp,
            climb_rate_control=self.climb_rate_control, rotation_rad_s=math.hypot(gf[0], gf[1])))
        if self.in_air and landed:
            self.in_air = False
            self.landed_since_us = t_us
            self.landed_state = mav.MAV_LANDED_STATE_ON_GROUND
            self.status_changes += 1
            self._text(t_us, mav.MAV_SEVERITY_INFO, "Landing detected")
        elif not self.in_air and not landed:
            self.in_air = True
            self.taken_off_since_arming = True
            self.landed_since_us = None
            self.landed_state = mav.MAV_LANDED_STATE_IN_AIR
            self.status_changes += 1
            self._text(t_us, mav.MAV_SEVERITY_INFO, "Takeoff detected")
        if self.in_air:
            landing = self.nav_state in (AUTO_LAND, AUTO_PRECLAND, DESCEND) or (
                self.nav_state == AUTO_RTL and self._rtl_phase == "land")
            ls = mav.MAV_LANDED_STATE_LANDING if landing else mav.MAV_LANDED_STATE_IN_AIR
            if ls != self.landed_state:
                self.landed_state = ls
                self.status_changes += 1

    @property
    def ground_contact(self) -> bool:
        return self.land_detector.ground_contact

    @property
    def maybe_landed(self) -> bool:
        return self.land_detector.maybe_landed

    @property
    def climb_rate_control(self) -> bool:
        """vehicle_control_mode.flag_control_climb_rate_enabled: PX4's position controller runs
        (every mode but offboard attitude / rates and Termination)."""
        if self.nav_state == TERMINATION:
            return False
        sp = self.setpoint
        return not (self.nav_state == OFFBOARD and sp is not None and sp.kind in ("attitude", "rates"))

    def _failsafe_action(self, t_us: int) -> None:
        """COM_OBL_RC_ACT (0 Position, 1 Altitude, 2 Stabilized need RC: there is none, so
        NAV_RCL_ACT applies), 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm."""
        act = int(self.params["COM_OBL_RC_ACT"])
        nav: int | None
        if act in (0, 1, 2):
            rcl = int(self.params["NAV_RCL_ACT"])  # 0 disabled, 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm
            if rcl == 6:
                nav = None
            else:
                nav = {0: AUTO_LOITER, 1: AUTO_LOITER, 2: AUTO_RTL, 3: AUTO_LAND, 5: TERMINATION}.get(rcl, AUTO_LOITER)
        elif act == 7:
            nav = None
        else:
            nav = {3: AUTO_RTL, 4: AUTO_LAND, 5: AUTO_LOITER, 6: TERMINATION}.get(act, AUTO_LOITER)
        if nav is None:
            self._do_disarm(t_us, "failsafe")
            return
        self._set_nav(nav, t_us)

    # --- position control (position_hz) -------------------------------------------------

    def update_position(self, t_us: int, dt: float) -> None:
        """Navigator + position controller: sets the attitude and thrust setpoints."""
        prm = self.params
        self._rates_direct = None
        self._yaw_ff = NAN
        self._vz_sp = NAN
        if not self.armed or self.nav_state == TERMINATION:
            self._att_sp = _level(self.eq)
            self._thrust_sp = 0.0
            self._hte_valid_since_us = None
            return
        nav = self.nav_state
        sp = self.setpoint
        if nav == OFFBOARD and sp is not None and sp.kind == "attitude":
            self._att_sp = sp.q
            self._thrust_sp = sp.thrust
            self._yaw_ff = sp.yaw_ff
            self.pos_ctrl.reset()
            self._hte_valid_since_us = None
            return
        if nav == OFFBOARD and sp is not None and sp.kind == "rates":
            self._att_sp = self.eq  # the attitude loop is off; resume from here
            self._rates_direct = sp.rates
            self._thrust_sp = sp.thrust
            self.pos_ctrl.reset()
            self._hte_valid_since_us = None
            return
        hp = self._hold_pos or (self.ex, self.ey, self.ez)
        pos = [hp[0], hp[1], hp[2]]
        vel_ff = [0.0, 0.0, 0.0]
        acc_ff = [0.0, 0.0, 0.0]
        vel_ctrl = [True, True, True]
        yaw = self._hold_yaw
        vmax_xy = prm["MPC_XY_CRUISE"]
        vmax_up, vmax_dn = prm["MPC_Z_VEL_MAX_UP"], prm["MPC_Z_VEL_MAX_DN"]
        idle = False
        if nav == OFFBOARD and sp is not None:
            vmax_xy = prm["MPC_XY_VEL_MAX"]
            pos = list(sp.pos)
            vel_ff = [0.0 if math.isnan(v) else v for v in sp.vel]
            acc_ff = [0.0 if math.isnan(a) else a for a in sp.acc]
            for i in range(3):
                if math.isnan(pos[i]) and math.isnan(sp.vel[i]):
                    if math.isnan(sp.acc[i]):
                        pos[i] = hp[i]  # nothing given on this axis: hold
                    else:
                        vel_ctrl[i] = False  # acceleration only (PX4 skips the velocity PID)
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
        elif nav in (AUTO_LAND, AUTO_PRECLAND, DESCEND):
            lx, ly = self._land_xy or (self.ex, self.ey)
            pos = [lx, ly, NAN]
            vel_ff[2] = self._land_speed()
            idle = not self.in_air
        elif nav == AUTO_RTL:
            pos, vel_ff, idle = self._rtl(t_us, pos, vel_ff)
        # on the ground PX4's position controller idles; so it does once the land detector says
        # maybe landed ("if we have maybe_landed, the mc_pos_control goes into idle")
        if idle or (self.in_air and self.maybe_landed):
            self._att_sp = _level(self.eq)
            self._thrust_sp = 0.0
            self.pos_ctrl.reset()
            self._hte_valid_since_us = None
            return
        if self.in_air and self._hte_valid_since_us is None:
            self._hte_valid_since_us = t_us
        elif not self.in_air:
            self._hte_valid_since_us = None
        self._position_control(pos, vel_ff, yaw, dt, vmax_xy, vmax_up, vmax_dn, acc_ff, vel_ctrl)

    def _land_speed(self) -> float:
        prm = self.params
        h = self.home[2] - self.ez
        return prm["MPC_LAND_SPEED"] if h < prm["MPC_LAND_ALT1"] else prm["MPC_Z_VEL_MAX_DN"]

    def _rtl(self, t_us: int, pos: list, vel_ff: list) -> tuple[list, list, bool]:
        prm = self.params
        hx, hy, hz = self.home
        ph = self._rtl_phase
        if ph == "climb":
            pos = [pos[0], pos[1], hz - self._rtl_alt]
            if hz - self.ez >= self._rtl_alt - 0.3:
                ph = "return"
        elif ph == "return":
            pos = [hx, hy, hz - self._rtl_alt]
            if math.hypot(self.ex - hx, self.ey - hy) < 0.5:
                ph = "descend"
        elif ph == "descend":
            target = min(self._rtl_alt, prm["RTL_DESCEND_ALT"])
            pos = [hx, hy, hz - target]
            if hz - self.ez <= target + 0.3:
                ph = "loiter"
        elif ph == "loiter":
            pos = [hx, hy, self.ez if self._hold_pos is None else pos[2]]
            if t_us - self._rtl_phase_since >= prm["RTL_LAND_DELAY"] * 1e6:
                ph = "land"
        if ph == "land":
            pos = [hx, hy, NAN]
            vel_ff = [0.0, 0.0, self._land_speed()]
        if ph != self._rtl_phase:
            self._rtl_phase = ph
            self._rtl_phase_since = t_us
            self._hold_pos = (self.ex, self.ey, self.ez)
            if ph == "land":
                self.status_changes += 1
        return pos, vel_ff, ph == "land" and not self.in_air

    def _position_control(self, pos, vel_ff, yaw: float, dt: float, vmax_xy: float, vmax_up: float,
                          vmax_dn: float, acc_ff=(0.0, 0.0, 0.0), vel_ctrl=(True, True, True)) -> None:
        """PX4 PositionControl (position_control.py) on PX4's estimate; the estimator's
        acceleration for the D term is the plant's."""
        pl = self.plant
        out = self.pos_ctrl.update(pos, vel_ff, yaw, dt, vmax_xy, vmax_up, vmax_dn, (self.ex, self.ey, self.ez),
                                   (self.evx, self.evy, self.evz), (pl.ax, pl.ay, pl.az), self.hover_thrust,
                                   acc_ff, vel_ctrl)
        self._att_sp, self._thrust_sp, self._vz_sp = out.att_sp, out.thrust_sp, out.vz_sp_ned_m_s

    # --- attitude + rate control + mixer (control_hz) -----------------------------------

    def update_attitude(self, dt: float, gyro_rad_s=None, q_wxyz=None) -> None:
        """Attitude P + rate PID + mixer (attitude_control.py) on what PX4 measures: the gyro
        sample (filtered as PX4's sensors module does) and the attitude estimate. Without them
        (tests), the truth."""
        pl = self.plant
        if gyro_rad_s is None:
            gyro_rad_s = (pl.wx, pl.wy, pl.wz)
        if q_wxyz is None:
            q_wxyz = (pl.qw, pl.qx, pl.qy, pl.qz)
        ctrl = self.att_ctrl
        ctrl.filter_gyro(gyro_rad_s, dt)
        if not self.armed or self.nav_state == TERMINATION:  # Termination: outputs off
            pl.set_motors(0.0, 0.0, 0.0, 0.0)
            ctrl.reset()
            return
        pl.set_motors(*ctrl.update(q_wxyz, self._att_sp, self._yaw_ff, self._rates_direct, self._thrust_sp,
                                   self.in_air, dt))
