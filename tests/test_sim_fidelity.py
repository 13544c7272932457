"""The sim's models against PX4 SIH's numbers (pure: no processes). The side-by-side flight with
real PX4 is tests/test_px4_fidelity.py."""

from __future__ import annotations

import itertools
import math
import statistics

import pytest

from schemas.messages import StatusText
from services.sim.batch import BatchSim
from services.sim.dynamics import Plant
from services.sim.ekf2_model import EKF2_SIH_REFERENCE, local_position_error_stats
from services.sim.params import SimParams
from services.sim.sensors import Sensors

ACCEPTED, REJECTED = 0, 1


def test_emulated_ekf2_errs_like_ekf2_on_real_px4_sih_within_30_percent():
    model = local_position_error_stats(seeds=20)
    ref = EKF2_SIH_REFERENCE
    for stat in ("abs_mean_m", "rms_m", "worst_m"):
        for axis in range(3):
            assert model[stat][axis] == pytest.approx(ref[stat][axis], rel=0.30), (stat, axis, model[stat])
    assert model["vz_rms_m_s"] == pytest.approx(ref["vz_rms_m_s"], rel=0.30)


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


def _texts(msgs) -> list[tuple[int, str]]:
    return [(m.t_us, m.text) for m in msgs if isinstance(m, StatusText)]


def _hover_then_touch_down(sim: BatchSim, thrust_after: float) -> list:
    sim.set_attitude_target((1, 0, 0, 0), thrust=0.7)
    assert sim.command("set_mode", mode="OFFBOARD")[0] == ACCEPTED
    assert sim.command("arm")[0] == ACCEPTED
    msgs = []
    for _ in range(100):  # climb 1 s
        sim.set_attitude_target((1, 0, 0, 0), thrust=0.7)
        msgs += sim.step(10)
    for _ in range(600):  # below hover thrust (0.49): down, and resting on the ground at 0.45
        sim.set_attitude_target((1, 0, 0, 0), thrust=thrust_after)
        msgs += sim.step(10)
    return msgs


def test_land_detector_refuses_disarm_until_thrust_is_cut_then_lands_in_three_stages():
    sim = BatchSim(seed=2, boot_arming_delay_s=0.2)
    sim.run_for(0.3)
    msgs = _hover_then_touch_down(sim, thrust_after=0.45)
    assert "Takeoff detected" in [t for _, t in _texts(msgs)]
    assert sim.truth.on_ground and sim.armed
    # on the ground but still at 0.45 thrust: not even ground contact (above 30 % of the way to hover)
    assert sim.command("disarm") == (REJECTED, ["Disarming denied: not landed"])
    ap = sim.autopilot
    assert not ap.ground_contact and not ap.maybe_landed and ap.in_air
    cut_us = sim.time_us
    msgs = []
    while sim.time_us - cut_us < 2_000_000 and not ap.maybe_landed:
        sim.set_attitude_target((1, 0, 0, 0), thrust=0.0)
        msgs += sim.step(10)
    maybe_s = (sim.time_us - cut_us) * 1e-6
    assert 0.6 <= maybe_s <= 1.0, maybe_s  # ground contact, then maybe landed: 1/3 s each (and a 50 Hz tick)
    assert sim.command("disarm")[0] == ACCEPTED and not sim.armed  # maybe landed is enough to disarm


def test_px4_land_mode_lands_after_its_stages_and_auto_disarms():
    sim = BatchSim(seed=4, boot_arming_delay_s=0.2)
    sim.run_for(0.3)
    sim.set_position_target(0.0, 0.0, -2.0)
    assert sim.command("set_mode", mode="OFFBOARD")[0] == ACCEPTED
    assert sim.command("arm")[0] == ACCEPTED
    for _ in range(80):
        sim.set_position_target(0.0, 0.0, -2.0)
        sim.step(50)
    assert sim.command("land")[0] == ACCEPTED
    msgs = []
    touchdown_us = None
    while sim.armed and sim.time_us < 40_000_000:
        msgs += sim.step(10)
        if touchdown_us is None and sim.truth.on_ground:
            touchdown_us = sim.time_us
    texts = _texts(msgs)
    landed_us = next(t for t, x in texts if x == "Landing detected")
    disarmed_us = next(t for t, x in texts if x == "Disarmed by landing")
    # LAND's descent has to wind its thrust down below 30-60 % of the way to hover, then to minimal
    # thrust: at least the three 1/3-s stages after the touchdown
    assert touchdown_us is not None and landed_us - touchdown_us >= 1_000_000
    assert disarmed_us - landed_us == pytest.approx(2_000_000, abs=40_000)  # COM_DISARM_LAND
