"""The quadrotor plant: 6-DOF rigid body, quaternion attitude, X geometry, per-motor first-order
lag, linear drag, angular damping, gravity, ground contact and wind. Pure: no I/O, no clock.

Frames: position and velocity in local NED (m, m/s), attitude ``q = (w, x, y, z)`` rotating body
FRD into NED, angular velocity in body FRD (rad/s). Motors in PX4's quad-X order:
0 front-right (CCW), 1 rear-left (CCW), 2 front-left (CW), 3 rear-right (CW), commands 0..1,
thrust linear in command (SIH): ``T_i = u_i * max_thrust_n``.

Scalar float math on purpose: for 3-vectors it is several times faster than numpy in CPython.
"""

from __future__ import annotations

import math
import random

from schemas.frames import quat_to_euler
from services.sim.params import SimParams


class Wind:
    """Mean wind plus gusts (first-order Gauss-Markov per axis), NED m/s; deterministic per seed."""

    def __init__(self, mean_ned_m_s=(0.0, 0.0, 0.0), gust_std_m_s: float = 0.0, gust_tau_s: float = 2.0,
                 seed: int = 0) -> None:
        self.mean = tuple(float(x) for x in mean_ned_m_s)
        if len(self.mean) != 3 or not all(math.isfinite(x) for x in self.mean):
            raise ValueError("wind mean must be 3 finite components (NED m/s)")
        self.gust_std = float(gust_std_m_s)
        self.gust_tau = max(float(gust_tau_s), 1e-3)
        self._rng = random.Random(seed ^ 0x5EED)
        self.gust = [0.0, 0.0, 0.0]

    def update(self, dt: float) -> tuple[float, float, float]:
        if self.gust_std > 0.0:
            a = math.exp(-dt / self.gust_tau)
            b = self.gust_std * math.sqrt(1.0 - a * a)
            g = self.gust
            gauss = self._rng.gauss
            for i in range(3):
                g[i] = a * g[i] + b * gauss(0.0, 1.0)
            return (self.mean[0] + g[0], self.mean[1] + g[1], self.mean[2] + g[2])
        return self.mean  # type: ignore[return-value]


class Plant:
    """Rigid-body state and the fixed-step integrator."""

    def __init__(self, p: SimParams, wind: Wind | None = None) -> None:
        self.p = p
        self.dt = 1.0 / p.physics_hz
        self.wind = wind
        self.wind_ned = wind.update(0.0) if wind is not None else (0.0, 0.0, 0.0)
        self._alpha = 1.0 - math.exp(-self.dt / p.motor_tau_s)
        self.reset()

    def reset(self, position_ned=(0.0, 0.0, 0.0), yaw_rad: float = 0.0) -> None:
        self.x, self.y, self.z = (float(v) for v in position_ned)
        self.vx = self.vy = self.vz = 0.0
        self.qw, self.qx, self.qy, self.qz = math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)
        self.wx = self.wy = self.wz = 0.0
        self.ax = self.ay = self.az = 0.0  # last NED acceleration (m/s^2)
        self.t0 = self.t1 = self.t2 = self.t3 = 0.0  # rotor thrusts, N
        self.u = [0.0, 0.0, 0.0, 0.0]  # motor commands 0..1
        self.ground_z = 0.0
        self.on_ground = self.z >= self.ground_z
        if self.on_ground:
            self.z = self.ground_z
        self.steps = 0

    def set_motors(self, u0: float, u1: float, u2: float, u3: float) -> None:
        u = self.u
        u[0] = 0.0 if u0 < 0.0 else 1.0 if u0 > 1.0 else u0
        u[1] = 0.0 if u1 < 0.0 else 1.0 if u1 > 1.0 else u1
        u[2] = 0.0 if u2 < 0.0 else 1.0 if u2 > 1.0 else u2
        u[3] = 0.0 if u3 < 0.0 else 1.0 if u3 > 1.0 else u3

    def update_wind(self, dt: float) -> None:
        if self.wind is not None:
            self.wind_ned = self.wind.update(dt)

    def integrate(self, n: int) -> None:
        """Advance ``n`` fixed steps with the current motor commands (semi-implicit Euler)."""
        p = self.p
        dt = self.dt
        alpha = self._alpha
        tmax = p.max_thrust_n
        c0, c1, c2, c3 = (u * tmax for u in self.u)
        inv_m = 1.0 / p.mass_kg
        g = p.gravity_m_s2
        kdv = p.drag_n_per_m_s * inv_m
        kdw = p.angular_damping_nm_per_rad_s
        ixx, iyy, izz = p.ixx_kg_m2, p.iyy_kg_m2, p.izz_kg_m2
        iixx, iiyy, iizz = 1.0 / ixx, 1.0 / iyy, 1.0 / izz
        lr, lp = p.arm_roll_m, p.arm_pitch_m
        kq = p.max_yaw_torque_nm / tmax
        wnx, wny, wnz = self.wind_ned
        gz = self.ground_z
        x, y, z = self.x, self.y, self.z
        vx, vy, vz = self.vx, self.vy, self.vz
        qw, qx, qy, qz = self.qw, self.qx, self.qy, self.qz
        wx, wy, wz = self.wx, self.wy, self.wz
        t0, t1, t2, t3 = self.t0, self.t1, self.t2, self.t3
        ax = ay = az = 0.0
        on_ground = self.on_ground
        hdt = 0.5 * dt
        for _ in range(n):
            # motors: first-order lag towards the commanded thrust
            t0 += (c0 - t0) * alpha
            t1 += (c1 - t1) * alpha
            t2 += (c2 - t2) * alpha
            t3 += (c3 - t3) * alpha
            f = (t0 + t1 + t2 + t3) * inv_m
            # thrust along body -z, rotated to NED (third column of R), drag on air-relative velocity
            ax = -f * 2.0 * (qx * qz + qw * qy) - kdv * (vx - wnx)
            ay = -f * 2.0 * (qy * qz - qw * qx) - kdv * (vy - wny)
            az = -f * (1.0 - 2.0 * (qx * qx + qy * qy)) - kdv * (vz - wnz) + g
            vx += ax * dt
            vy += ay * dt
            vz += az * dt
            x += vx * dt
            y += vy * dt
            z += vz * dt
            # torques (body FRD): X geometry, yaw from rotor drag, damping, gyroscopic term
            mx = lr * (-t0 + t1 + t2 - t3) - kdw * wx - (wy * izz * wz - wz * iyy * wy)
            my = lp * (t0 - t1 + t2 - t3) - kdw * wy - (wz * ixx * wx - wx * izz * wz)
            mz = kq * (t0 + t1 - t2 - t3) - kdw * wz - (wx * iyy * wy - wy * ixx * wx)
            wx += mx * iixx * dt
            wy += my * iiyy * dt
            wz += mz * iizz * dt
            # q' = 1/2 q (x) (0, w)
            dqw = -(qx * wx + qy * wy + qz * wz) * hdt
            dqx = (qw * wx + qy * wz - qz * wy) * hdt
            dqy = (qw * wy + qz * wx - qx * wz) * hdt
            dqz = (qw * wz + qx * wy - qy * wx) * hdt
            qw += dqw
            qx += dqx
            qy += dqy
            qz += dqz
            s = 1.5 - 0.5 * (qw * qw + qx * qx + qy * qy + qz * qz)  # first-order renormalisation
            qw *= s
            qx *= s
            qy *= s
            qz *= s
            # ground contact: rests without sinking or bouncing (inelastic, full friction), its
            # attitude kept, as PX4 SIH's fake ground (src/modules/simulation/simulator_sih/sih.cpp,
            # equations_of_motion: velocity and body rates zeroed, the attitude not touched). A
            # levelling here would turn the vehicle without a rate the gyro could see: a vehicle
            # landing tilted (into wind) left every attitude estimate that many degrees off
            if z >= gz and vz >= 0.0:
                z = gz
                vx = vy = vz = 0.0
                ax = ay = az = 0.0
                wx = wy = wz = 0.0
                on_ground = True
            else:
                on_ground = False
        self.x, self.y, self.z = x, y, z
        self.vx, self.vy, self.vz = vx, vy, vz
        self.qw, self.qx, self.qy, self.qz = qw, qx, qy, qz
        self.wx, self.wy, self.wz = wx, wy, wz
        self.t0, self.t1, self.t2, self.t3 = t0, t1, t2, t3
        self.ax, self.ay, self.az = ax, ay, az
        self.on_ground = on_ground
        self.steps += n

    # --- derived quantities -------------------------------------------------------------

    def specific_force_frd(self) -> tuple[float, float, float]:
        """What an ideal accelerometer reads now: R^T (a - g), body FRD, m/s^2."""
        return self.specific_force_from_accel_ned(self.ax, self.ay, self.az)

    def specific_force_from_accel_ned(self, ax: float, ay: float, az: float) -> tuple[float, float, float]:
        """R^T (a - g) for a given NED acceleration (e.g. the mean over an IMU interval)."""
        qw, qx, qy, qz = self.qw, self.qx, self.qy, self.qz
        fx, fy, fz = ax, ay, az - self.p.gravity_m_s2
        # R^T v (rows of R^T are the columns of R)
        return (
            (1 - 2 * (qy * qy + qz * qz)) * fx + 2 * (qx * qy + qw * qz) * fy + 2 * (qx * qz - qw * qy) * fz,
            2 * (qx * qy - qw * qz) * fx + (1 - 2 * (qx * qx + qz * qz)) * fy + 2 * (qy * qz + qw * qx) * fz,
            2 * (qx * qz + qw * qy) * fx + 2 * (qy * qz - qw * qx) * fy + (1 - 2 * (qx * qx + qy * qy)) * fz,
        )

    def euler(self) -> tuple[float, float, float]:
        return quat_to_euler(self.qw, self.qx, self.qy, self.qz)

    def motor_thrusts(self) -> tuple[float, float, float, float]:
        return (self.t0, self.t1, self.t2, self.t3)



