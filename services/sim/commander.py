"""PX4's commander, as the sim's autopilot runs it (pure, no I/O, no clock; every entry point takes
the sim time ``t_us``): arming and its checks, the user's mode intention, DO_SET_MODE's verdict,
the offboard-loss failsafe, the land detector's verdict taken as in-air / landed, auto-disarm,
and what HEARTBEAT reports of it. The rest of the autopilot (autopilot.py) provides the offboard
signal, the land detector and the hooks called on a mode change, arming and disarming.

The rules follow PX4's sources (v1.17 development line; the files are named where each rule is)
and what real PX4 SITL does at the MAVLink link. Mode numbers, names and custom_mode packing come
from ``services.px4.modes``, MAVLink constants from ``services.px4.mavlink``: no PX4 table is
redefined here. Both the batch API and the MAVLink shell drive it through the autopilot.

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

from services.px4 import mavlink as mav
from services.px4 import modes as pm

# nav_states the commander acts on (numbers from services.px4.modes)
AUTO_MISSION, AUTO_LOITER, AUTO_RTL = pm.NAV_AUTO_MISSION, pm.NAV_AUTO_LOITER, pm.NAV_AUTO_RTL
TERMINATION, OFFBOARD = pm.NAV_TERMINATION, pm.NAV_OFFBOARD
AUTO_TAKEOFF, AUTO_LAND = pm.NAV_AUTO_TAKEOFF, pm.NAV_AUTO_LAND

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


class Commander:
    """The commander's state and rules for one vehicle."""

    def __init__(self, params: dict[str, float], boot_arming_delay_s: float) -> None:
        self.params = params
        self.boot_arming_delay_s = boot_arming_delay_s
        self.nav_state = AUTO_LOITER
        self.user_intent = AUTO_LOITER
        self.nav_after_disarm = AUTO_LOITER  # UserModeIntention::_nav_state_after_disarming
        self.armed = False
        self.failsafe = False
        self.in_air = False  # vehicle_land_detected, as the commander last took it
        self.landed_state = mav.MAV_LANDED_STATE_ON_GROUND
        self.taken_off_since_arming = False
        self.armed_since_us = 0
        self.landed_since_us: int | None = None
        self.texts: list[tuple[int, int, str]] = []  # outbox: (t_us, severity, text)
        self.counters: dict[str, int] = {}
        self.status_changes = 0  # increments on every externally visible state change
        self._last_reject_text_us: int | None = None

    # --- what the rest of the autopilot provides -----------------------------------------

    def signal_ok(self, t_us: int) -> bool:
        """The offboard signal (offboard_control_mode fresh)."""
        raise NotImplementedError

    @property
    def offboard_attitude(self) -> bool:
        """The last offboard_control_mode runs the attitude controller."""
        raise NotImplementedError

    @property
    def maybe_landed(self) -> bool:
        """The land detector's maybe_landed (disarming in air needs it)."""
        raise NotImplementedError

    def _on_ground(self) -> bool:
        """The vehicle rests on the ground (at arming: the land detector starts landed)."""
        raise NotImplementedError

    def _mode_entered(self, nav: int, t_us: int) -> None:
        """A mode was (re-)entered: the navigator takes its hold point."""

    def _armed(self, t_us: int) -> None:
        """Just armed: home, land detector, controllers."""

    def _disarmed(self) -> None:
        """Just disarmed: land detector landed, controllers reset."""

    def _text(self, t_us: int, severity: int, text: str) -> None:
        self.texts.append((t_us, severity, text))

    def _count(self, key: str) -> None:
        self.counters[key] = self.counters.get(key, 0) + 1

    def _set_nav(self, nav: int, t_us: int) -> None:
        if nav != self.nav_state:
            self.nav_state = nav
            self.status_changes += 1
            self._mode_entered(nav, t_us)

    # --- modes and HEARTBEAT -------------------------------------------------------------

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

    # --- arming checks -------------------------------------------------------------------

    def estimator_ready(self, t_us: int) -> bool:
        return t_us >= self.boot_arming_delay_s * 1e6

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
        if not all(math.isfinite(v) for v in (p1, p2, p3)):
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
            self._mode_entered(nav, t_us)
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
        self.in_air = not self._on_ground()
        self.landed_since_us = t_us
        self._armed(t_us)
        self._mode_entered(self.nav_state, t_us)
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
        self.landed_state = mav.MAV_LANDED_STATE_ON_GROUND
        self.status_changes += 1
        self._text(t_us, mav.MAV_SEVERITY_INFO, f"Disarmed by {reason}")
        # UserModeIntention::onDisarm: back to the last mode that does not prevent arming
        # (a failsafe Termination stays)
        self.failsafe = False
        if self.nav_state != TERMINATION:
            self.user_intent = self.nav_after_disarm
            self._set_nav(self.user_intent, t_us)
        self._disarmed()

    # --- the commander's tick ------------------------------------------------------------

    def check_offboard_loss(self, t_us: int) -> None:
        """The offboard-loss failsafe: armed in Offboard without a signal for COM_OF_LOSS_T."""
        if self.armed and self.nav_state == OFFBOARD and not self.failsafe and not self.signal_ok(t_us):
            self.failsafe = True
            self.status_changes += 1
            self._text(t_us, mav.MAV_SEVERITY_CRITICAL, "Failsafe activated")
            self._failsafe_action(t_us)

    def land_detected(self, t_us: int, landed: bool, landing: bool) -> None:
        """vehicle_land_detected as the commander takes it ("Takeoff detected", "Landing detected");
        in air, LANDING while the navigator lands."""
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
            ls = mav.MAV_LANDED_STATE_LANDING if landing else mav.MAV_LANDED_STATE_IN_AIR
            if ls != self.landed_state:
                self.landed_state = ls
                self.status_changes += 1

    def auto_disarm(self, t_us: int) -> None:
        """COM_DISARM_LAND after a landing, COM_DISARM_PRFLT when armed and never took off."""
        prm = self.params
        if not self.armed or self.in_air or self.landed_since_us is None:
            return
        if self.taken_off_since_arming:
            delay = prm["COM_DISARM_LAND"]
            if delay > 0 and t_us - self.landed_since_us >= delay * 1e6:
                self._do_disarm(t_us, "landing")
        else:
            delay = prm["COM_DISARM_PRFLT"]
            if delay > 0 and t_us - self.armed_since_us >= delay * 1e6:
                self._do_disarm(t_us, "auto preflight disarming")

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
