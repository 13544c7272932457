"""One simulated vehicle: plant + sensors + emulated PX4 on one fixed-step clock.

``SimCore.advance(n)`` runs ``n`` physics steps; on the step grid it samples the IMU
(imu_hz), the barometer (baro_hz) and the GPS (gps_hz), runs the attitude/rate controllers and the mixer
(control_hz) and the commander + position controller (position_hz). Samples are appended to
``imu_out`` / ``baro_out`` / ``gps_out`` for whichever shell drives the core (batch API or MAVLink).
The sim boot clock is ``t_us = steps * 1e6 / physics_hz``: every timestamp comes from it.
"""

from __future__ import annotations

import math

from services.sim.autopilot import Autopilot
from services.sim.dynamics import Plant, Wind
from services.sim.params import SimParams
from services.sim.sensors import Sensors


def _div(physics_hz: float, hz: float) -> int:
    return max(1, round(physics_hz / hz))


class SimCore:
    def __init__(self, params: SimParams | None = None, seed: int = 0, noise: float = 1.0,
                 wind: Wind | None = None) -> None:
        self.p = p = params or SimParams()
        if wind is None and (any(p.wind_ned_m_s) or p.gust_std_m_s > 0):
            wind = Wind(p.wind_ned_m_s, p.gust_std_m_s, p.gust_tau_s, seed=seed)
        self.plant = Plant(p, wind)
        self.sensors = Sensors(p, seed=seed, noise=noise)
        self.ap = Autopilot(p, self.plant)
        self.steps = 0
        self.physics_hz = p.physics_hz
        self.imu_div = _div(p.physics_hz, p.imu_hz)
        self.ctrl_div = _div(p.physics_hz, p.control_hz)
        self.pos_div = _div(p.physics_hz, p.position_hz)
        # baro and GPS on the IMU's grid: SIH's loop runs at the IMU rate and every sensor is
        # sampled on one of its steps (8 Hz GPS: every 31st 4-ms step, 124 ms)
        self.baro_div = self.imu_div * max(1, round(p.physics_hz / p.baro_hz / self.imu_div))
        self.gps_div = self.imu_div * max(1, round(p.physics_hz / p.gps_hz / self.imu_div))
        self.base_div = math.gcd(math.gcd(math.gcd(self.imu_div, self.ctrl_div), math.gcd(self.pos_div, self.baro_div)),
                                 self.gps_div)
        self.imu_dt = self.imu_div / p.physics_hz
        self.ctrl_dt = self.ctrl_div / p.physics_hz
        self.pos_dt = self.pos_div / p.physics_hz
        self.baro_dt = self.baro_div / p.physics_hz
        self._us_per_step = 1e6 / p.physics_hz
        self.imu_out: list[tuple] = []
        self.baro_out: list[tuple[int, float, float, float]] = []  # (t_us, alt_amsl_m, hpa, temp_c)
        self.gps_out: list[tuple] = []  # (t_us, lat_deg, lon_deg, alt_msl_m, vn, ve, vd)
        self.collect = True

    @property
    def t_us(self) -> int:
        return round(self.steps * self._us_per_step)

    def advance(self, n: int) -> None:
        plant = self.plant
        base = self.base_div
        while n > 0:
            k = self.steps
            m = base - (k % base)
            if m > n:
                m = n
            plant.integrate(m)
            k += m
            self.steps = k
            n -= m
            if k % base == 0:
                self._events(k)

    def _events(self, k: int) -> None:
        t_us = round(k * self._us_per_step)
        ap = self.ap
        if k % self.imu_div == 0:  # always sampled: the emulated PX4's rate controller reads the gyro
            sample = self.sensors.imu(self.plant, t_us, self.imu_dt, accel=self.collect)
            if sample is not None:
                self.imu_out.append(sample)
        if k % self.baro_div == 0 and self.collect:
            alt, hpa, temp = self.sensors.baro(self.plant, self.baro_dt)
            self.baro_out.append((t_us, alt, hpa, temp))
        if k % self.gps_div == 0 and self.collect:
            self.gps_out.append((t_us, *self.sensors.gps(self.plant)))
        if k % self.pos_div == 0:
            self.plant.update_wind(self.pos_dt)
            # PX4's controllers and land detector act on its estimate, not on the truth
            ap.set_estimate(self.sensors.local_position(self.plant, t_us), self.sensors.attitude_q(self.plant, t_us))
            ap.update_commander(t_us)
            ap.update_position(t_us, self.pos_dt)
        if k % self.ctrl_div == 0:
            ap.update_attitude(self.ctrl_dt, self.sensors.last_gyro, self.sensors.attitude_q(self.plant, t_us))
