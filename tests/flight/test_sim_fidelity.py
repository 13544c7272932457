"""The sim against PX4 SIH's numbers over long runs: IMU noise per axis through PX4's integrator,
and a seed giving the same whole flight. The side-by-side flight with real PX4 is
tests/flight/test_px4_fidelity.py."""

from __future__ import annotations

import itertools
import math
import statistics

import pytest

from services.sim.dynamics import Plant
from services.sim.params import SimParams
from services.sim.sensors import Sensors


def _imu_stats(thrusting: bool, n: int = 20000) -> tuple[list[float], list[float], float]:
    p = SimParams()
    s = Sensors(p, seed=3)
    pl = Plant(p)
    pl.t0 = pl.t1 = pl.t2 = pl.t3 = 2.45 if thrusting else 0.0
    samples = [s.imu(pl, 4000 * (k + 1), 0.004) for k in range(n)]
    cols = list(zip(*samples, strict=True))
    accel = [statistics.pstdev(cols[1 + i]) for i in range(3)]
    gyro = [statistics.pstdev(cols[4 + i]) for i in range(3)]
    x = [v - statistics.fmean(cols[2]) for v in cols[2]]
    lag1 = sum(a * b for a, b in itertools.pairwise(x)) / sum(a * a for a in x)
    return accel, gyro, lag1


def test_imu_noise_is_sihs_per_axis_averaged_by_px4s_integrator():
    accel, gyro, lag1 = _imu_stats(thrusting=True)
    half = 1 / math.sqrt(2)  # the average of two independent draws
    assert accel == pytest.approx([0.5 * half, 1.7 * half, 1.4 * half], rel=0.03)
    assert gyro == pytest.approx([0.14 * half, 0.07 * half, 0.03 * half], rel=0.03)
    assert lag1 == pytest.approx(0.5, abs=0.03)  # neighbours share a draw, as PX4's HIGHRES_IMU
    accel, gyro, _ = _imu_stats(thrusting=False)  # rotors off: SIH's lower level
    assert accel == pytest.approx([0.1 * half] * 3, rel=0.03)
    assert gyro == pytest.approx([0.01 * half] * 3, rel=0.03)


def test_a_seed_gives_the_same_whole_flight():
    """Determinism with every noise source on (SIH's IMU, baro, GPS, the EKF2 emulation, the noisy
    gyro in PX4's rate loop): the same seed flies the same flight, another seed another one."""
    from harness.simflight import BatchFlight, wait_boot
    from services.controller.mission import mission_from_dict

    def fly(seed: int):
        m = mission_from_dict({"name": "t", "steps": [{"takeoff": 2.0}, {"hold": 2.0}, {"land": True}]})
        f = BatchFlight(m, seed=seed)
        wait_boot(f, 6.0)
        assert f.fly(timeout_s=60.0) and f.seq.success
        return [(s.t, s.x, s.y, s.z) for s in f.log.truth], f.log.texts

    first, again, other = fly(3), fly(3), fly(4)
    assert first == again
    assert first != other
