"""Sensor models on the plant's true state: IMU (specific force + gyro in body FRD, white noise,
bias random walk, range clipping), barometer (noise + slow drift) and PX4's estimator outputs
(local position, attitude) with small noise. Pure and deterministic for a given seed.

Each output has its own random generator, derived from the seed and the output's name, so the
IMU noise sequence does not depend on which other outputs are read or how often (stream rates,
batch outputs)."""

from __future__ import annotations

import math
import random

from services.frames import euler_to_quat, quat_to_euler
from services.sim.dynamics import Plant
from services.sim.params import SimParams

SEA_LEVEL_PA = 101325.0
ATT_ERR_TAU_S = 4.0  # correlation time of the attitude estimate error


def alt_to_pressure_pa(alt_amsl_m: float) -> float:
    """ISA troposphere (what PX4 inverts to get pressure_alt)."""
    return SEA_LEVEL_PA * (1.0 - 2.25577e-5 * alt_amsl_m) ** 5.25588


def pressure_to_alt_m(pressure_pa: float) -> float:
    return (1.0 - (pressure_pa / SEA_LEVEL_PA) ** (1.0 / 5.25588)) / 2.25577e-5


def sensor_rng(seed: int, name: str) -> random.Random:
    """The generator of one sensor: seeded from (seed, name), independent of the others."""
    return random.Random(f"services.sim.sensors/{int(seed)}/{name}")


class Sensors:
    def __init__(self, p: SimParams, seed: int = 0, noise: float = 1.0) -> None:
        if not (math.isfinite(noise) and noise >= 0.0):
            raise ValueError(f"noise scale must be finite and >= 0, got {noise}")
        self.p = p
        self.noise = noise
        self.rng_imu = sensor_rng(seed, "imu")
        self.rng_baro = sensor_rng(seed, "baro")
        self.rng_local_position = sensor_rng(seed, "local_position")
        self.rng_attitude = sensor_rng(seed, "attitude")
        g = self.rng_imu.gauss
        n = noise
        self.accel_bias = [g(0.0, p.accel_bias_init_m_s2 * n) for _ in range(3)]
        self.gyro_bias = [g(0.0, p.gyro_bias_init_rad_s * n) for _ in range(3)]
        self.baro_offset_m = 0.0
        ga = self.rng_attitude.gauss
        self.att_err = [ga(0.0, p.att_noise_rad * n) for _ in range(3)]  # slowly varying estimate error
        self.last_imu_t_us: int | None = None
        self._v_at_last_imu: tuple[float, float, float] | None = None
        self.z_reset_counter = 0
        self._att_t_us: int | None = None

    def imu(self, plant: Plant, t_us: int, dt_s: float) -> tuple:
        """One IMU sample: (t_us, ax, ay, az, gx, gy, gz, accel_clip, gyro_clip, dt_s).

        The accelerometer reads the mean specific force over the sample interval (the velocity
        change over it, as a real IMU's delta-velocity does), so short events such as the
        touchdown impulse are in the data even though the physics runs faster than the IMU."""
        p = self.p
        v_now = (plant.vx, plant.vy, plant.vz)
        v_then = self._v_at_last_imu
        self._v_at_last_imu = v_now
        if v_then is None:
            sf = plant.specific_force_frd()
        else:
            inv = 1.0 / dt_s
            sf = plant.specific_force_from_accel_ned((v_now[0] - v_then[0]) * inv, (v_now[1] - v_then[1]) * inv,
                                                     (v_now[2] - v_then[2]) * inv)
        n = self.noise
        gauss = self.rng_imu.gauss
        ba, bg = self.accel_bias, self.gyro_bias
        if n > 0.0:
            sa = p.accel_bias_rw_m_s2_sqrt_s * n * math.sqrt(dt_s)
            sg = p.gyro_bias_rw_rad_s_sqrt_s * n * math.sqrt(dt_s)
            ba[0] += gauss(0.0, sa)
            ba[1] += gauss(0.0, sa)
            ba[2] += gauss(0.0, sa)
            bg[0] += gauss(0.0, sg)
            bg[1] += gauss(0.0, sg)
            bg[2] += gauss(0.0, sg)
            na, ng = p.accel_noise_m_s2 * n, p.gyro_noise_rad_s * n
            fx, fy, fz = sf
            ax = fx + ba[0] + gauss(0.0, na)
            ay = fy + ba[1] + gauss(0.0, na)
            az = fz + ba[2] + gauss(0.0, na)
            gx = plant.wx + bg[0] + gauss(0.0, ng)
            gy = plant.wy + bg[1] + gauss(0.0, ng)
            gz = plant.wz + bg[2] + gauss(0.0, ng)
        else:
            ax, ay, az = sf
            gx, gy, gz = plant.wx, plant.wy, plant.wz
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
            self.baro_offset_m += g(0.0, p.baro_drift_m_sqrt_s * n * math.sqrt(dt_s))
            alt = p.home_alt_amsl_m - plant.z + self.baro_offset_m + g(0.0, p.baro_noise_m * n)
        else:
            alt = p.home_alt_amsl_m - plant.z
        return alt, alt_to_pressure_pa(alt) / 100.0, p.imu_temperature_c

    def local_position(self, plant: Plant) -> tuple[float, float, float, float, float, float]:
        """PX4's estimate of NED position and velocity (truth + small noise)."""
        n = self.noise
        if n > 0.0:
            g = self.rng_local_position.gauss
            sp, sv = self.p.pos_noise_m * n, self.p.vel_noise_m_s * n
            return (plant.x + g(0.0, sp), plant.y + g(0.0, sp), plant.z + g(0.0, sp),
                    plant.vx + g(0.0, sv), plant.vy + g(0.0, sv), plant.vz + g(0.0, sv))
        return plant.x, plant.y, plant.z, plant.vx, plant.vy, plant.vz

    def attitude(self, plant: Plant, t_us: int) -> tuple[tuple[float, float, float, float],
                                                       tuple[float, float, float], tuple[float, float, float]]:
        """PX4's attitude estimate at sim time ``t_us``: (q_wxyz, (roll, pitch, yaw), (p, q, r)
        bias-corrected rates). The estimate error is a Gauss-Markov process on the sim clock
        (time constant ATT_ERR_TAU_S), so its statistics do not depend on how often it is read;
        two reads at the same time agree."""
        r, pt, y = quat_to_euler(plant.qw, plant.qx, plant.qy, plant.qz)
        n = self.noise
        if n > 0.0:
            e = self.att_err
            last = self._att_t_us
            if last is None or t_us > last:
                dt = 0.02 if last is None else (t_us - last) * 1e-6
                self._att_t_us = t_us
                a = math.exp(-dt / ATT_ERR_TAU_S)
                b = self.p.att_noise_rad * n * math.sqrt(1.0 - a * a)
                g = self.rng_attitude.gauss
                for i in range(3):
                    e[i] = a * e[i] + b * g(0.0, 1.0)
            r, pt, y = r + e[0], pt + e[1], y + e[2]
            y = (y + math.pi) % (2 * math.pi) - math.pi
            q = euler_to_quat(r, pt, y)
        else:
            q = (plant.qw, plant.qx, plant.qy, plant.qz)
        return q, (r, pt, y), (plant.wx, plant.wy, plant.wz)
