"""PX4's navigator for the modes the sim's autopilot flies by itself (pure, no I/O): Hold, Takeoff,
Land and Return, each as the position (and vertical speed) PX4's position controller is given.

After src/modules/navigator (loiter.cpp, takeoff.cpp, land.cpp, rtl.cpp / rtl_direct.cpp) and
src/modules/flight_mode_manager (FlightTaskAuto, FlightTaskLand) of the PX4 v1.17 development
line, reduced to what a multirotor without a mission does: hold where the mode was entered;
take off to MIS_TAKEOFF_ALT above home; land straight down (MPC_Z_VEL_MAX_DN above
MPC_LAND_ALT1, MPC_LAND_SPEED below); return: climb to the return altitude (RTL_RETURN_ALT, lower
inside the RTL_CONE_ANG cone), fly home, descend to RTL_DESCEND_ALT, wait RTL_LAND_DELAY, land.
Positions are NED metres in PX4's local frame; ``home`` is where the vehicle armed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from services.px4 import modes as pm

NAN = float("nan")
LAND_MODES = pm.LANDING_NAV_STATES


@dataclass
class NavTarget:
    """What the position controller is given: position (NaN: that axis free), velocity
    feed-forward, and idle (on the ground: the controller idles)."""

    pos: list[float]
    vel_ff: list[float]
    idle: bool = False


class Navigator:
    def __init__(self, params: dict[str, float], home_ned_m: tuple[float, float, float]) -> None:
        self.params = params
        self.home = home_ned_m
        self.hold_pos: tuple[float, float, float] | None = None
        self.hold_yaw = 0.0
        self.land_xy: tuple[float, float] | None = None
        self.rtl_phase = ""
        self.rtl_alt = 0.0
        self.rtl_phase_since_us = 0
        self.rtl_landings = 0  # Return reached its landing phase (a visible state change)

    def enter_mode(self, nav: int, t_us: int, pos_ned_m: tuple[float, float, float], yaw_rad: float) -> None:
        """A mode was (re-)entered at the estimate ``pos_ned_m``, heading ``yaw_rad``."""
        x, y, z = pos_ned_m
        self.hold_pos = (x, y, z)
        self.hold_yaw = yaw_rad
        self.land_xy = (x, y)
        if nav == pm.NAV_AUTO_RTL:
            self.rtl_phase = "climb"
            self.rtl_phase_since_us = t_us
            h = self.home[2] - z
            d = math.hypot(x - self.home[0], y - self.home[1])
            ret = self.params["RTL_RETURN_ALT"]
            cone = self.params["RTL_CONE_ANG"]
            if 0.0 < cone < 90.0:
                ret = min(ret, max(d / math.tan(math.radians(cone)), 2.0))
            self.rtl_alt = max(h, ret)

    def landing(self, nav: int) -> bool:
        """The mode is landing now (vehicle_land_detected's LANDING while in air)."""
        return nav in LAND_MODES or (nav == pm.NAV_AUTO_RTL and self.rtl_phase == "land")

    def takeoff_done(self, z_ned_m: float) -> bool:
        """Takeoff reached MIS_TAKEOFF_ALT above home (to 0.1 m): the navigator switches to Hold."""
        return self.home[2] - z_ned_m >= self.params["MIS_TAKEOFF_ALT"] - 0.1

    def land_speed(self, z_ned_m: float) -> float:
        prm = self.params
        h = self.home[2] - z_ned_m
        return prm["MPC_LAND_SPEED"] if h < prm["MPC_LAND_ALT1"] else prm["MPC_Z_VEL_MAX_DN"]

    def target(self, nav: int, t_us: int, pos_ned_m: tuple[float, float, float], in_air: bool) -> NavTarget:
        """The target of an auto mode (Hold, Takeoff, Land, Descend, Return); any other mode holds."""
        hp = self.hold_pos or pos_ned_m
        pos = [hp[0], hp[1], hp[2]]
        if nav == pm.NAV_AUTO_LOITER:
            return NavTarget(pos, [0.0, 0.0, 0.0], idle=not in_air)
        if nav == pm.NAV_AUTO_TAKEOFF:
            return NavTarget([hp[0], hp[1], self.home[2] - self.params["MIS_TAKEOFF_ALT"]], [0.0, 0.0, 0.0])
        if nav in LAND_MODES:
            lx, ly = self.land_xy or (pos_ned_m[0], pos_ned_m[1])
            return NavTarget([lx, ly, NAN], [0.0, 0.0, self.land_speed(pos_ned_m[2])], idle=not in_air)
        if nav == pm.NAV_AUTO_RTL:
            return self._rtl(t_us, pos, pos_ned_m, in_air)
        return NavTarget(pos, [0.0, 0.0, 0.0])

    def _rtl(self, t_us: int, pos: list, est: tuple[float, float, float], in_air: bool) -> NavTarget:
        prm = self.params
        hx, hy, hz = self.home
        ex, ey, ez = est
        vel_ff = [0.0, 0.0, 0.0]
        ph = self.rtl_phase
        if ph == "climb":
            pos = [pos[0], pos[1], hz - self.rtl_alt]
            if hz - ez >= self.rtl_alt - 0.3:
                ph = "return"
        elif ph == "return":
            pos = [hx, hy, hz - self.rtl_alt]
            if math.hypot(ex - hx, ey - hy) < 0.5:
                ph = "descend"
        elif ph == "descend":
            target = min(self.rtl_alt, prm["RTL_DESCEND_ALT"])
            pos = [hx, hy, hz - target]
            if hz - ez <= target + 0.3:
                ph = "loiter"
        elif ph == "loiter":
            pos = [hx, hy, ez if self.hold_pos is None else pos[2]]
            if t_us - self.rtl_phase_since_us >= prm["RTL_LAND_DELAY"] * 1e6:
                ph = "land"
        if ph == "land":
            pos = [hx, hy, NAN]
            vel_ff = [0.0, 0.0, self.land_speed(ez)]
        if ph != self.rtl_phase:
            self.rtl_phase = ph
            self.rtl_phase_since_us = t_us
            self.hold_pos = est
            if ph == "land":
                self.rtl_landings += 1
        return NavTarget(pos, vel_ff, idle=ph == "land" and not in_air)
