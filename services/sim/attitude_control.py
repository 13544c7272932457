"""PX4's multicopter attitude and rate controllers (pure), on the gyro as PX4 filters it:

- the gyro low-passed at IMU_GYRO_CUTOFF and its derivative at IMU_DGYRO_CUTOFF (PX4's sensors
  module, VehicleAngularVelocity.cpp);
- AttitudeControl (src/modules/mc_att_control/AttitudeControl/AttitudeControl.cpp): P on the
  quaternion error (MC_ROLL_P, MC_PITCH_P, MC_YAW_P), the yaw-rate feed-forward about NED z,
  rates limited to MC_*RATE_MAX; offboard body rates bypass it;
- RateControl (src/lib/rate_control/rate_control.cpp): P on the rate error, I limited (only in
  the air), D on the measured angular acceleration -> normalised torques;
- then the mixer (mixer.py) -> motor commands.
"""

from __future__ import annotations

import math

from services.sim.control_math import clip, lowpass_alpha
from services.sim.mixer import mix


class AttitudeRateControl:
    def __init__(self, params: dict[str, float]) -> None:
        self.params = params
        self.gyro_f = [0.0, 0.0, 0.0]  # the rate controller's gyro (low-passed)
        self.dgyro_f = [0.0, 0.0, 0.0]  # its derivative (low-passed)
        self._lp_key: tuple | None = None
        self._lp = (1.0, 1.0, 250.0)
        self.rate_int = [0.0, 0.0, 0.0]
        self.rate_sp = (0.0, 0.0, 0.0)
        self.torque_sp = (0.0, 0.0, 0.0)

    def reset(self) -> None:
        self.rate_int = [0.0, 0.0, 0.0]

    def filter_gyro(self, gyro_rad_s, dt: float) -> None:
        """One gyro sample through PX4's filters (runs armed or not, as PX4's sensors module)."""
        prm = self.params
        gf, df = self.gyro_f, self.dgyro_f
        key = (prm["IMU_GYRO_CUTOFF"], prm["IMU_DGYRO_CUTOFF"], dt)
        if key != self._lp_key:  # the gains change only with the parameters
            self._lp_key = key
            self._lp = (lowpass_alpha(key[0], dt), lowpass_alpha(key[1], dt), 1.0 / dt)
        a, ad, inv_dt = self._lp
        g0, g1, g2 = gf
        f0 = g0 + a * (gyro_rad_s[0] - g0)
        f1 = g1 + a * (gyro_rad_s[1] - g1)
        f2 = g2 + a * (gyro_rad_s[2] - g2)
        gf[0], gf[1], gf[2] = f0, f1, f2
        df[0] += ad * ((f0 - g0) * inv_dt - df[0])
        df[1] += ad * ((f1 - g1) * inv_dt - df[1])
        df[2] += ad * ((f2 - g2) * inv_dt - df[2])

    def update(self, q_wxyz, att_sp, yaw_ff: float, rates_direct, thrust_sp: float, in_air: bool,
               dt: float) -> tuple[float, float, float, float]:
        """Attitude (or direct body rates) -> rates -> torques -> motor commands 0..1."""
        prm = self.params
        qw, qx, qy, qz = q_wxyz
        if rates_direct is not None:  # offboard body rates: the attitude loop is bypassed
            rr, rp, ry = rates_direct
        else:
            dw, dx, dy, dz = att_sp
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
            if yaw_ff == yaw_ff:  # yaw rate feed-forward about NED z, in body axes
                rr += 2.0 * (qx * qz - qw * qy) * yaw_ff
                rp += 2.0 * (qy * qz + qw * qx) * yaw_ff
                ry += (1.0 - 2.0 * (qx * qx + qy * qy)) * yaw_ff
            d2r = math.pi / 180.0
            lr, lp, ly = prm["MC_ROLLRATE_MAX"] * d2r, prm["MC_PITCHRATE_MAX"] * d2r, prm["MC_YAWRATE_MAX"] * d2r
            rr = clip(rr, -lr, lr)
            rp = clip(rp, -lp, lp)
            ry = clip(ry, -ly, ly)
        self.rate_sp = (rr, rp, ry)
        wx, wy, wz = self.gyro_f
        df = self.dgyro_f
        e0, e1, e2 = rr - wx, rp - wy, ry - wz
        ri = self.rate_int
        tr = prm["MC_ROLLRATE_P"] * e0 + ri[0] - prm["MC_ROLLRATE_D"] * df[0]
        tp = prm["MC_PITCHRATE_P"] * e1 + ri[1] - prm["MC_PITCHRATE_D"] * df[1]
        ty = prm["MC_YAWRATE_P"] * e2 + ri[2]
        thrust = clip(thrust_sp, 0.0, 1.0)
        if in_air:
            ri[0] = clip(ri[0] + prm["MC_ROLLRATE_I"] * e0 * dt, -0.3, 0.3)
            ri[1] = clip(ri[1] + prm["MC_PITCHRATE_I"] * e1 * dt, -0.3, 0.3)
            ri[2] = clip(ri[2] + prm["MC_YAWRATE_I"] * e2 * dt, -0.3, 0.3)
        self.torque_sp = (tr, tp, ty)
        return mix(thrust, tr, tp, ty)
