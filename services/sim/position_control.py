"""PX4's multicopter position controller (pure): PX4 PositionControl
(src/modules/mc_pos_control/PositionControl/PositionControl.cpp): P position -> velocity
setpoint (limited), PID velocity -> acceleration (plus the acceleration feed-forward), then
``_accelerationControl``: acceleration -> a thrust vector along body z (tilt limited to
MPC_TILTMAX_AIR, collective scaled by the hover thrust, within MPC_THR_MIN..MPC_THR_MAX), with the
velocity integrators' anti-windup. The attitude setpoint follows from the thrust vector and the
yaw (ControlMath::bodyzToAttitude)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from services.sim.control_math import bodyz_to_attitude, clip


@dataclass(frozen=True)
class PositionOutput:
    att_sp: tuple[float, float, float, float]
    thrust_sp: float  # collective, 0..1
    vz_sp_ned_m_s: float  # the vertical velocity setpoint (the land detector's "in descend")


class PositionControl:
    def __init__(self, params: dict[str, float], gravity_m_s2: float) -> None:
        self.params = params  # PX4's parameters (the autopilot's dict: set_param changes them here too)
        self.g = gravity_m_s2
        self.vel_int = [0.0, 0.0, 0.0]

    def reset(self) -> None:
        self.vel_int = [0.0, 0.0, 0.0]

    def update(self, pos, vel_ff, yaw: float, dt: float, vmax_xy: float, vmax_up: float, vmax_dn: float,
               est_pos, est_vel, est_acc, hover_thrust: float, acc_ff=(0.0, 0.0, 0.0),
               vel_ctrl=(True, True, True)) -> PositionOutput:
        """One step on PX4's estimate (``est_*``, NED). A NaN position axis is not held (velocity
        feed-forward only); an axis without velocity control takes the acceleration setpoint alone."""
        prm = self.params
        g = self.g
        kp = (prm["MPC_XY_P"], prm["MPC_XY_P"], prm["MPC_Z_P"])
        vsp = [0.0, 0.0, 0.0]
        for i in range(3):
            vsp[i] = vel_ff[i] + (0.0 if math.isnan(pos[i]) else kp[i] * (pos[i] - est_pos[i]))
        nxy = math.hypot(vsp[0], vsp[1])
        if nxy > vmax_xy:
            vsp[0] *= vmax_xy / nxy
            vsp[1] *= vmax_xy / nxy
        vsp[2] = clip(vsp[2], -vmax_up, vmax_dn)
        kvp = (prm["MPC_XY_VEL_P_ACC"], prm["MPC_XY_VEL_P_ACC"], prm["MPC_Z_VEL_P_ACC"])
        kvi = (prm["MPC_XY_VEL_I_ACC"], prm["MPC_XY_VEL_I_ACC"], prm["MPC_Z_VEL_I_ACC"])
        kvd = (prm["MPC_XY_VEL_D_ACC"], prm["MPC_XY_VEL_D_ACC"], prm["MPC_Z_VEL_D_ACC"])
        vi = self.vel_int
        a_sp = [0.0, 0.0, 0.0]
        err = [0.0, 0.0, 0.0]
        for i in range(3):
            if vel_ctrl[i]:
                err[i] = vsp[i] - est_vel[i]
                # PX4: D on the estimator's acceleration (only the xy D gain is set)
                a_sp[i] = acc_ff[i] + kvp[i] * err[i] + vi[i] - kvd[i] * est_acc[i]
            else:
                a_sp[i] = acc_ff[i]
        # acceleration -> thrust (PX4 _accelerationControl)
        ht = hover_thrust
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
            if not vel_ctrl[i]:
                continue
            if i == 2 and ((sat and err[2] < 0) or (collective >= -thr_min and err[2] > 0)):
                continue
            vi[i] = clip(vi[i] + kvi[i] * err[i] * dt, -g, g)
        return PositionOutput(bodyz_to_attitude(thr_vec, yaw),
                              math.sqrt(thr_vec[0] ** 2 + thr_vec[1] ** 2 + thr_vec[2] ** 2), vsp[2])
