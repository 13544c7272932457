"""The one scripted PX4 the tests share (pure: no I/O, time is an argument).

What the controller and the bridge need of PX4, and nothing more: the commander's mode and arming
latches with the verdicts and status texts PX4 gives (src/modules/commander/Commander.cpp,
arming checks in src/modules/commander/HealthAndArmingChecks/), the heartbeat's delayed view of
them (the armed bit and mode travel in the 1 Hz HEARTBEAT), a vertical point mass that takes the
offboard thrust, PX4 flying a LAND by itself, the land detector's verdict
(src/modules/land_detector/MulticopterLandDetector.cpp) and the auto-disarm after landing
(COM_DISARM_LAND). The socket-free sequencer tests (``ScriptedPX4``), the Zenoh-level fake stack
(``FakeVehicle``) and the MAVLink peer (``harness/px4_peer.py``) wrap this model; none has its own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

G = 9.80665
# MAV_RESULT, as PX4 answers COMMAND_LONG
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED = 0, 1, 2, 3
RESULT_NAMES = {ACCEPTED: "ACCEPTED", TEMPORARILY_REJECTED: "TEMPORARILY_REJECTED", DENIED: "DENIED",
                UNSUPPORTED: "UNSUPPORTED", 4: "FAILED", -1: "NONE"}
# PX4's land detector: "maybe landed" needs thrust <= MPC_MANTHR_MIN (0.08) + 0.01
LAND_THRUST_MAX = 0.09
LAND_DESCENT_M_S = 0.7  # PX4's LAND (MPC_LAND_SPEED)


@dataclass(frozen=True)
class Verdict:
    """PX4's final answer to a command: a MAV_RESULT and the status texts it sends with it."""

    result: int
    texts: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        return self.result == ACCEPTED


class VehicleModel:
    """PX4 and its vehicle, vertically. ``step(dt, now)`` advances the physics and the land
    detector; ``command(...)`` is the commander; ``setpoint(thrust, now)`` an offboard setpoint;
    ``heartbeat()`` latches what the next status shows."""

    def __init__(self, hover: float = 0.49, land_detect_s: float = 0.0, auto_disarm_s: float | None = 2.0,
                 disarmed_landed_s: float = 0.0, signal_timeout_s: float = 1.0, boot_delay_s: float = 0.0) -> None:
        self.hover = hover  # thrust that holds the vehicle
        self.land_detect_s = land_detect_s  # land detector: conditions met this long before "landed"
        self.auto_disarm_s = auto_disarm_s  # COM_DISARM_LAND: disarm this long after landed (None: never)
        self.disarmed_landed_s = disarmed_landed_s  # disarmed counts as landed after this (the hysteresis)
        self.signal_timeout_s = signal_timeout_s  # offboard signal lost without a setpoint this long
        self.boot_delay_s = boot_delay_s  # arming refused ("heading estimate not stable") before this
        self.arm_refusals = 0  # the next arm commands refused with PX4's pre-flight text
        self.land_refusals = 0  # the next land commands refused (commander busy)
        self.nav = "AUTO_LOITER"
        self.armed = False
        self.hb_nav, self.hb_armed = self.nav, self.armed  # what the last heartbeat said
        self.z = 0.0  # NED, m; the ground is 0
        self.vz = 0.0
        self.thrust = 0.0  # the last offboard setpoint's thrust PX4 took
        self.applied_thrust = 0.0  # the thrust PX4 applies now (what its land detector sees)
        self.last_sp_t = -math.inf
        self.landed = True  # the land detector's verdict
        self.taken_off = False  # since arming (PX4's _have_taken_off_since_arming)
        self.landed_since: float | None = None
        self._maybe_landed_since: float | None = None

    # --- the commander ----------------------------------------------------------------------

    def offboard_signal(self, now: float) -> bool:
        return now - self.last_sp_t < self.signal_timeout_s

    def setpoint(self, thrust: float, now: float) -> None:
        self.last_sp_t = now
        if self.nav == "OFFBOARD":
            self.thrust = thrust

    def set_armed(self, armed: bool) -> None:
        if armed and not self.armed:
            self.taken_off = False
        self.armed = armed

    def command(self, command: str, mode: str | None, now: float, force: bool = False) -> Verdict:
        """The commander's verdict on ``command`` (set_mode, arm, disarm, land), applied when accepted."""
        if command == "set_mode":
            if mode == "OFFBOARD" and self.armed and not self.offboard_signal(now):
                return Verdict(TEMPORARILY_REJECTED, ("Switching to Offboard is currently not available",))
            self.nav = mode or self.nav
            return Verdict(ACCEPTED)
        if command == "arm":
            if not force and self.arm_refusals > 0:
                self.arm_refusals -= 1
                return Verdict(DENIED, ("Preflight Fail: heading estimate not stable",))
            if not force and now < self.boot_delay_s:
                return Verdict(DENIED, ("Preflight Fail: heading estimate not stable",))
            if not force and self.nav == "OFFBOARD" and not self.offboard_signal(now):
                return Verdict(TEMPORARILY_REJECTED, ("Arming denied: Resolve system health failures first",))
            self.set_armed(True)
            return Verdict(ACCEPTED, ("Armed by external command",))
        if command == "disarm":
            if not force and not self.landed:
                return Verdict(TEMPORARILY_REJECTED, ("Disarming denied: not landed",))
            self.set_armed(False)
            return Verdict(ACCEPTED, ("Disarmed by external command",))
        if command == "land":
            if self.land_refusals > 0:
                self.land_refusals -= 1
                return Verdict(TEMPORARILY_REJECTED, ("Landing denied: busy",))
            self.nav = "AUTO_LAND"
            return Verdict(ACCEPTED)
        return Verdict(UNSUPPORTED)

    def heartbeat(self) -> None:
        self.hb_nav, self.hb_armed = self.nav, self.armed

    # --- the vehicle --------------------------------------------------------------------------

    def step(self, dt: float, now: float) -> None:
        """``dt`` of vertical flight ending at ``now``: thrust, ground, land detector, auto-disarm."""
        if not self.armed:
            f = 0.0
        elif self.nav == "OFFBOARD":
            f = self.thrust if self.offboard_signal(now) else 0.0
        else:  # PX4 flying itself (Land, Hold, RTL): descend at its landing speed
            # (more thrust when descending faster than that, less when slower)
            f = self.hover * (1 + 0.5 * (self.vz - LAND_DESCENT_M_S)) if self.z < 0 else 0.0
        self.applied_thrust = f
        self.vz += (G - G * f / self.hover) * dt
        self.z += self.vz * dt
        if self.z >= 0.0:
            self.z, self.vz = 0.0, min(0.0, self.vz)
        self._land_detector(now)
        if self.armed and self.landed and self.taken_off and self.auto_disarm_s is not None:
            self.landed_since = self.landed_since if self.landed_since is not None else now
            if now - self.landed_since >= self.auto_disarm_s:
                self.set_armed(False)
                self._land_detector(now)
        else:
            self.landed_since = None

    def landed_state(self) -> int:
        """MAV_LANDED_STATE: 1 on the ground, 2 in the air."""
        return 1 if self.landed else 2

    def _land_detector(self, now: float) -> None:
        """Disarmed is landed (after the hysteresis); armed, landed once on the ground without
        vertical motion at low thrust for ``land_detect_s``; any of them failing is "in air" at once."""
        if not self.armed:
            if not self.landed:
                since = self._maybe_landed_since
                self._maybe_landed_since = since if since is not None else now
                self.landed = now - self._maybe_landed_since >= self.disarmed_landed_s
            if self.landed:
                self._maybe_landed_since = None
            return
        maybe = self.z >= 0.0 and abs(self.vz) < 0.05 and self.applied_thrust <= LAND_THRUST_MAX
        if not maybe:
            self.landed, self._maybe_landed_since = False, None
            self.taken_off = True
            return
        if self._maybe_landed_since is None:
            self._maybe_landed_since = now
        if now - self._maybe_landed_since >= self.land_detect_s:
            self.landed = True
