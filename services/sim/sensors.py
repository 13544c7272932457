"""Sensor models on the plant's true state, with PX4 SIH's models and numbers (see params.py):
IMU (specific force + gyro in body FRD, white noise per axis at SIH's two levels, averaged with
the previous sample as PX4's integrator does, range clipping), barometer (white noise at the rate
PX4 streams it), GPS (SIH's white noise at 8 Hz, geodetic) and PX4's estimator outputs
(local position and attitude errors that wander like EKF2's on SIH). Pure and deterministic for
a given seed.

Each output has its own random generator, derived from the seed and the output's name, so the
IMU noise sequence does not depend on which other outputs are read or how often (stream rates,
batch outputs)."""

from __future__ import annotations

import hashlib
import math
import random

import numpy as np

from schemas.frames import euler_to_quat, quat_to_euler
from services.sim.dynamics import Plant
from services.sim.params import SimParams

SEA_LEVEL_PA = 101325.0
ACTIVITY_TAU_S = 1.0  # how fast EKF2's errors grow after the rotors start (and shrink after)
EARTH_RADIUS_M = 6371000.0  # PX4 CONSTANTS_RADIUS_OF_EARTH (map projection)


def alt_to_pressure_pa(alt_amsl_m: float) -> float:
    """ISA troposphere (what PX4 inverts to get pressure_alt)."""
    return SEA_LEVEL_PA * (1.0 - 2.25577e-5 * alt_amsl_m) ** 5.25588


def pressure_to_alt_m(pressure_pa: float) -> float:
    return (1.0 - (pressure_pa / SEA_LEVEL_PA) ** (1.0 / 5.25588)) / 2.25577e-5


def sensor_rng(seed: int, name: str) -> random.Random:
    """The generator of one sensor: seeded from (seed, name), independent of the others."""
    return random.Random(f"services.sim.sensors/{int(seed)}/{name}")


class NormalBlocks:
    """Standard normal draws for the IMU, made in blocks by numpy (a tenth of the cost of one
    ``random.gauss`` each) from a generator seeded like :func:`sensor_rng`."""

    BLOCK = 6 * 1024

    def __init__(self, seed: int, name: str) -> None:
        digest = hashlib.sha256(f"services.sim.sensors/{int(seed)}/{name}".encode()).digest()
        self._gen = np.random.Generator(np.random.PCG64(int.from_bytes(digest[:16], "little")))
        self.buf: list[float] = []
        self.i = 0

    def refill(self) -> list[float]:
        self.buf = self._gen.standard_normal(self.BLOCK).tolist()
        self.i = 0
        return self.buf


def ned_to_geodetic(lat0_deg: float, lon0_deg: float, alt0_m: float, x_n: float, y_e: float,
                    z_d: float) -> tuple[float, float, float]:
    """Local NED (m) around (lat0, lon0, alt0) to (lat_deg, lon_deg, alt_m): PX4's azimuthal
    equidistant map projection (src/lib/geo/geo.cpp, MapProjection::reproject)."""
    lat0, lon0 = math.radians(lat0_deg), math.radians(lon0_deg)
    xr, yr = x_n / EARTH_RADIUS_M, y_e / EARTH_RADIUS_M
    c = math.hypot(xr, yr)
    if c == 0.0:
        return lat0_deg, lon0_deg, alt0_m - z_d
    sin_c, cos_c = math.sin(c), math.cos(c)
    sin_lat0, cos_lat0 = math.sin(lat0), math.cos(lat0)
    lat = math.asin(cos_c * sin_lat0 + xr * sin_c * cos_lat0 / c)
    lon = lon0 + math.atan2(yr * sin_c, c * cos_lat0 * cos_c - xr * sin_lat0 * sin_c)
    return math.degrees(lat), math.degrees(lon), alt0_m - z_d


class GaussMarkov:
    """First-order Gauss-Markov processes (one per axis) on the sim clock: stationary std ``std``,
    time constant ``tau_s``. Stepped by elapsed time in steps of at least ``step_us`` (held in
    between: these errors change over seconds), so the statistics do not depend on how often it
    is read; two reads at the same time agree."""

    def __init__(self, rng: random.Random, std, tau_s: float, start_random: bool = True,
                 step_us: int = 20_000) -> None:
        self.rng = rng
        self.std = tuple(std)
        self.tau_s = tau_s
        self.step_us = step_us
        self.x = [rng.gauss(0.0, s) if start_random else 0.0 for s in self.std]
        self.t_us: int | None = None
        self._coef: dict[int, tuple[float, float]] = {}  # elapsed us -> (a, sqrt(1 - a^2))
        self.version = 0  # increments on every step (lets readers cache what they derive from x)

    def at(self, t_us: int) -> list[float]:
        last = self.t_us
        if last is None:
            self.t_us = t_us
        elif t_us - last >= self.step_us:
            self.t_us = t_us
            d = t_us - last
            c = self._coef.get(d)
            if c is None:
                a = math.exp(-d * 1e-6 / self.tau_s)
                c = self._coef[d] = (a, math.sqrt(1.0 - a * a))
                if len(self._coef) > 64:
                    self._coef.clear()
            a, b = c
            g = self.rng.gauss
            x = self.x
            for i, s in enumerate(self.std):
                x[i] = a * x[i] + b * s * g(0.0, 1.0)
            self.version += 1
        return self.x


class Sensors:
    def __init__(self, p: SimParams, seed: int = 0, noise: float = 1.0) -> None:
        if not (math.isfinite(noise) and noise >= 0.0):
            raise ValueError(f"noise scale must be finite and >= 0, got {noise}")
        self.p = p
        self.noise = noise
        self.rng_imu = sensor_rng(seed, "imu")
        self.rng_baro = sensor_rng(seed, "baro")
        self.rng_gps = sensor_rng(seed, "gps")
        n = noise
        g = self.rng_imu.gauss
        self.accel_bias = [g(0.0, p.accel_bias_init_m_s2 * n) for _ in range(3)]
        self.gyro_bias = [g(0.0, p.gyro_bias_init_rad_s * n) for _ in range(3)]
        self._prev_noise = (0.0,) * 6  # last raw IMU noise draw (accel xyz, gyro xyz)
        self._normals = NormalBlocks(seed, "imu_noise")
        self.baro_offset_m = 0.0
        self.baro_wander_m = 0.0
        # EKF2-like estimate errors: a fast and a slow position part, velocity, attitude
        def scale(v):
            return tuple(x * n for x in v)

        self.pos_err = GaussMarkov(sensor_rng(seed, "local_position"), scale(p.pos_err_std_m), p.pos_err_tau_s)
        self.pos_err_slow = GaussMarkov(sensor_rng(seed, "local_position_slow"), scale(p.pos_err_slow_std_m),
                                        p.pos_err_slow_tau_s, start_random=False)
        self.vel_err = GaussMarkov(sensor_rng(seed, "local_velocity"), scale(p.vel_err_std_m_s), p.vel_err_tau_s)
        self.att_err = GaussMarkov(sensor_rng(seed, "attitude"), scale(p.att_err_std_rad), p.att_err_tau_s)
        self._q_err: tuple[float, float, float, float] | None = None
        self._q_err_version = -1
        # how hard EKF2 is being shaken: 1 in flight, 0.6 on the ground with the rotors thrusting
        # (SIH's big IMU noise), 0.08 with them off (real SIH flights: vz error 0.18, 0.1-0.14 and
        # 0.015 m/s RMS); low-passed, it scales the fast errors
        self.activity = 0.08
        self._activity_t_us: int | None = None
        self.gps_pos_noise = [0.0, 0.0, 0.0]
        self.gps_vel_noise = [0.0, 0.0, 0.0]
        self.last_imu_t_us: int | None = None
        self._v_at_last_imu: tuple[float, float, float] | None = None
        self.z_reset_counter = 0
        self.last_gyro = (0.0, 0.0, 0.0)  # the newest gyro sample (what PX4's rate controller reads)

    def imu(self, plant: Plant, t_us: int, dt_s: float, accel: bool = True) -> tuple | None:
        """One IMU sample: (t_us, ax, ay, az, gx, gy, gz, accel_clip, gyro_clip, dt_s); with
        ``accel`` False only the gyro for PX4's rate loop (``last_gyro``) and None (the same random
        draws either way, so what is read never changes the flight).

        The accelerometer reads the mean specific force over the sample interval (the velocity
        change over it, as a real IMU's delta-velocity does), so short events such as the
        touchdown impulse are in the data even though the physics runs faster than the IMU.
        The noise is SIH's: its level depends on whether the rotors produce thrust, and each
        output averages the new draw with the previous one (PX4's trapezoidal integration)."""
        p = self.p
        v_now = (plant.vx, plant.vy, plant.vz)
        v_then = self._v_at_last_imu
        self._v_at_last_imu = v_now
        if not accel:
            sf = (0.0, 0.0, 0.0)
        elif v_then is None:
            sf = plant.specific_force_frd()
        else:
            inv = 1.0 / dt_s
            sf = plant.specific_force_from_accel_ned((v_now[0] - v_then[0]) * inv, (v_now[1] - v_then[1]) * inv,
                                                     (v_now[2] - v_then[2]) * inv)
        n = self.noise
        ba, bg = self.accel_bias, self.gyro_bias
        if n > 0.0:
            gauss = self.rng_imu.gauss
            if p.accel_bias_rw_m_s2_sqrt_s > 0.0 or p.gyro_bias_rw_rad_s_sqrt_s > 0.0:
                sa = p.accel_bias_rw_m_s2_sqrt_s * n * math.sqrt(dt_s)
                sg = p.gyro_bias_rw_rad_s_sqrt_s * n * math.sqrt(dt_s)
                for i in range(3):
                    ba[i] += gauss(0.0, sa)
                    bg[i] += gauss(0.0, sg)
            if plant.t0 + plant.t1 + plant.t2 + plant.t3 > 1e-6:  # SIH: _T_B longer than FLT_EPSILON
                na0, na1, na2 = p.accel_noise_m_s2
                ng0, ng1, ng2 = p.gyro_noise_rad_s
            else:
                na0 = na1 = na2 = p.accel_noise_idle_m_s2
                ng0 = ng1 = ng2 = p.gyro_noise_idle_rad_s
            nb = self._normals
            i = nb.i
            buf = nb.buf if i + 6 <= len(nb.buf) else nb.refill()
            i = nb.i
            w0, w1, w2, w3, w4, w5 = buf[i:i + 6]
            nb.i = i + 6
            raw = (w0 * na0 * n, w1 * na1 * n, w2 * na2 * n, w3 * ng0 * n, w4 * ng1 * n, w5 * ng2 * n)
            pr = self._prev_noise
            self._prev_noise = raw
            fx, fy, fz = sf
            ax = fx + ba[0] + 0.5 * (raw[0] + pr[0])
            ay = fy + ba[1] + 0.5 * (raw[1] + pr[1])
            az = fz + ba[2] + 0.5 * (raw[2] + pr[2])
            gx = plant.wx + bg[0] + 0.5 * (raw[3] + pr[3])
            gy = plant.wy + bg[1] + 0.5 * (raw[4] + pr[4])
            gz = plant.wz + bg[2] + 0.5 * (raw[5] + pr[5])
        else:
            ax, ay, az = sf
            gx, gy, gz = plant.wx, plant.wy, plant.wz
        self.last_gyro = (gx, gy, gz)
        if not accel:
            return None
        ra, rg = p.accel_range_m_s2, p.gyro_range_rad_s
        ca = cg = 0
        if ax > ra or ax < -ra:
            ca |= 1
            ax = ra if ax > 0 else -ra
        if ay > ra or ay < -ra:
            ca |= 2
            ay = ra if ay > 0 else -ra
        if az > ra or az < -ra:
            ca |= 4
            az = ra if az > 0 else -ra
        if gx > rg or gx < -rg:
            cg |= 1
            gx = rg if gx > 0 else -rg
        if gy > rg or gy < -rg:
            cg |= 2
            gy = rg if gy > 0 else -rg
        if gz > rg or gz < -rg:
            cg |= 4
            gz = rg if gz > 0 else -rg
        return (t_us, ax, ay, az, gx, gy, gz, ca, cg, dt_s)

    def baro(self, plant: Plant, dt_s: float) -> tuple[float, float, float]:
        """(pressure_alt_amsl_m, abs_pressure_hpa, temperature_c) with noise and drift."""
        p = self.p
        n = self.noise
        if n > 0.0:
            g = self.rng_baro.gauss
            if p.baro_drift_m_sqrt_s > 0.0:
                self.baro_offset_m += g(0.0, p.baro_drift_m_sqrt_s * n * math.sqrt(dt_s))
            a = math.exp(-dt_s / p.baro_wander_tau_s)
            self.baro_wander_m = a * self.baro_wander_m + p.baro_wander_std_m * n * math.sqrt(1.0 - a * a) * g(0.0, 1.0)
            alt = (p.home_alt_amsl_m - plant.z * (1.0 + p.baro_scale_error) + self.baro_offset_m
                   + self.baro_wander_m + g(0.0, p.baro_noise_m * n))
        else:
            alt = p.home_alt_amsl_m - plant.z
        return alt, alt_to_pressure_pa(alt) / 100.0, p.imu_temperature_c

    def gps(self, plant: Plant) -> tuple[float, float, float, float, float, float]:
        """One GPS fix, SIH's sensor_gps_sim: (lat_deg, lon_deg, alt_msl_m, vn, ve, vd m/s)."""
        p = self.p
        n = self.noise
        pn, vn = self.gps_pos_noise, self.gps_vel_noise
        if n > 0.0:
            g = self.rng_gps.gauss
            for i in range(3):
                pn[i] = g(0.0, p.gps_pos_noise_m[i] * n)
                vn[i] = g(0.0, p.gps_vel_noise_m_s[i] * n)
        lat, lon, alt = ned_to_geodetic(p.px4["SIH_LOC_LAT0"], p.px4["SIH_LOC_LON0"], p.home_alt_amsl_m,
                                        plant.x + pn[0], plant.y + pn[1], plant.z + pn[2])
        return lat, lon, alt, plant.vx + vn[0], plant.vy + vn[1], plant.vz + vn[2]

    def local_position(self, plant: Plant, t_us: int) -> tuple[float, float, float, float, float, float]:
        """PX4's estimate of NED position and velocity at sim time ``t_us``: truth plus EKF2-like
        wandering errors (a mean offset, a fast and a slow Gauss-Markov part)."""
        if self.noise <= 0.0:
            return plant.x, plant.y, plant.z, plant.vx, plant.vy, plant.vz
        last = self._activity_t_us
        if last is None or t_us > last:
            dt = 0.0 if last is None else (t_us - last) * 1e-6
            self._activity_t_us = t_us
            thrusting = plant.t0 + plant.t1 + plant.t2 + plant.t3 > 1e-6
            target = 1.0 if not plant.on_ground else 0.6 if thrusting else 0.08
            self.activity += (target - self.activity) * (1.0 - math.exp(-dt / ACTIVITY_TAU_S))
        kf = self.activity  # the fast parts
        km = 0.5 + 0.5 * kf  # the mean: about half of it at boot
        ef, es, ev = self.pos_err.at(t_us), self.pos_err_slow.at(t_us), self.vel_err.at(t_us)
        m, n = self.p.pos_err_mean_m, self.noise
        return (plant.x + km * m[0] * n + kf * ef[0] + es[0], plant.y + km * m[1] * n + kf * ef[1] + es[1],
                plant.z + km * m[2] * n + kf * ef[2] + es[2],
                plant.vx + kf * ev[0], plant.vy + kf * ev[1], plant.vz + kf * ev[2])

    def attitude(self, plant: Plant, t_us: int) -> tuple[tuple[float, float, float, float],
                                                       tuple[float, float, float], tuple[float, float, float]]:
        """PX4's attitude estimate at sim time ``t_us``: (q_wxyz, (roll, pitch, yaw), (p, q, r)
        bias-corrected rates). The estimate error is a Gauss-Markov process per axis on the sim
        clock, stepped at 50 Hz (EKF2 on SIH: about 1.4 deg roll, 1.3 deg pitch, several deg yaw)."""
        q = self.attitude_q(plant, t_us)
        return q, quat_to_euler(*q), (plant.wx, plant.wy, plant.wz)

    def attitude_q(self, plant: Plant, t_us: int) -> tuple[float, float, float, float]:
        """Only the quaternion of :meth:`attitude` (what PX4's attitude controller reads): the true
        attitude turned by the error (roll, pitch, yaw angles about the body axes)."""
        if self.noise <= 0.0:
            return (plant.qw, plant.qx, plant.qy, plant.qz)
        att = self.att_err
        e = att.at(t_us)
        if self._q_err_version != att.version or self._q_err is None:
            m, n = self.p.att_err_mean_rad, self.noise
            self._q_err = euler_to_quat(m[0] * n + e[0], m[1] * n + e[1], m[2] * n + e[2])
            self._q_err_version = att.version
        aw, ax, ay, az = plant.qw, plant.qx, plant.qy, plant.qz
        bw, bx, by, bz = self._q_err
        return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)
