"""Identification in flight (``VerticalParams.thrust_id``): the strapdown channel the drag's fit
regresses on, the covariance kept a covariance when the fit hands the model its drag, the hover
thrust and drag of a vehicle the filter was not told, and a touchdown the accelerometer never
shows with the drag a consider parameter. Pure: the filter and test_vertical's plant, no I/O."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.estimator.ekf import make_ekf
from services.estimator.vertical import VZ, C
from tests.unit.estimator.test_vertical import (
    SBALT,
    G,
    Plant,
    descend_onto_the_ground,
    hold,
    lossy_link,
    take_off,
    thrust_params,
)


def _watch(e, pl: Plant, every: int = 1):
    """Record (t_s, strapdown vz - true vz, min eigenvalue of P, id open) after every IMU step."""
    v = e.vert
    orig = v.predict
    out: list[tuple[float, float, float, bool]] = []
    n = [0]

    def predict(*a, **kw):
        orig(*a, **kw)
        n[0] += 1
        if n[0] % every == 0:
            out.append((pl.t_us * 1e-6, v.strapdown.vz - pl.vz, float(np.linalg.eigvalsh(np.array(v.P)).min()),
                        v.id_open_us is not None))

    v.predict = predict
    return out


def test_the_strapdown_channel_follows_the_climb_the_identification_opens_in():
    """The fit regresses the accelerometer on the strapdown channel's speed: it must be the
    vehicle's from the take-off on (before: started at 0 when the identification opened, 0.3 m up
    in a 2 m/s climb, and never corrected by the altimeter, it was 2 m/s off while hovering and the
    fit's drag and gain with it)."""
    kt = 18.5
    e = make_ekf("default", thrust_params())
    pl = Plant(kt, seed=1)
    rec = _watch(e, pl)
    take_off(e, pl, G / kt, z_sp=-2.0, seconds=8.0)
    hold(e, pl, -4.0, G / kt, 6.0)
    opened = [r for r in rec if r[3]]
    assert opened, "the identification never opened"
    errs = [r[1] for r in opened]
    assert abs(errs[0]) < 0.1  # the climb's speed when it opens
    assert math.sqrt(float(np.mean(np.square(errs)))) < 0.06 and max(abs(x) for x in errs) < 0.25


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_drag_handed_to_the_model_keeps_the_covariance_positive(seed):
    """A short take-off (1 m): the fit's drag is taken while the filter's states are correlated with
    the drag's consider variance. Setting a smaller variance under the old cross-covariances is no
    covariance (the filter diverged on it: k_T's variance went negative, k_T to -87)."""
    kt = 19.6
    e = make_ekf("default", thrust_params(thrust_gain_init_m_s2=kt))
    pl = Plant(kt, seed=seed)
    rec = _watch(e, pl, every=5)
    take_off(e, pl, G / kt, z_sp=-1.0, seconds=8.0)
    hold(e, pl, -2.5, G / kt, 4.0)
    hold(e, pl, -1.0, G / kt, 4.0)
    assert e.vert.finite() and e.vert.id_open_us is not None
    assert min(r[2] for r in rec) > -1e-9
    assert e.vert.x[3] == pytest.approx(kt, abs=0.3)


@pytest.mark.parametrize(("kt", "drag"), [(25.0, 0.5), (14.0, 1.5), (49.0, 0.17)])
def test_a_vehicle_the_filter_was_not_told_is_identified(kt, drag):
    """The plant's gain and drag both off the configured 19.6 and 1.0: after a take-off, a climb
    and a descent the hover thrust is known to 0.02 (and says so), the drag to 20 % (0.08 1/s), and
    the model carries the hover. 49: T/W 5, where the gain the accelerometer implies in the take-off
    climb was 78 and the model flew 7 s out of the gate until the fit's gain was taken."""
    e = make_ekf("default", thrust_params())
    pl = Plant(kt, drag_1_s=drag, seed=4)
    hover = G / kt
    take_off(e, pl, hover, z_sp=-2.0, seconds=8.0)
    hold(e, pl, -4.0, hover, 6.0)
    hold(e, pl, -1.5, hover, 6.0)
    ident = e.vert.identity()
    assert ident.hover_thrust == pytest.approx(hover, abs=0.02)
    assert ident.converged
    tol = max(0.2 * drag, 0.08)  # 20 %, or 0.08 1/s (0.16 m/s^2 at 2 m/s) for a small drag
    assert ident.drag_z_1_s == pytest.approx(drag, abs=tol)
    assert e.vert.x[C] == pytest.approx(drag, abs=tol)
    rows: list = []
    hold(e, pl, -1.5, hover, 3.0, rows)
    assert all(r[5] == "thrust" for r in rows)
    assert math.sqrt(float(np.mean([(r[2] - r[4]) ** 2 for r in rows]))) < 0.05


@pytest.mark.parametrize("seed", [0, 1, 3])
def test_a_touchdown_no_imu_sample_shows_is_found_by_the_altimeter_with_identification(seed):
    """test_vertical's touchdown the accelerometer never shows, with every IMU sample the stop is
    in lost (the plant's ground stops the vehicle over 2-3 samples), so the altimeter alone can
    find it, with the drag identified (near the ground not a consider parameter: its correlations
    widened the altimeter's gate and the speed error was found 10 s late, 0.8 m into the ground)."""
    kt = 19.6
    e = make_ekf("default", thrust_params(thrust_gain_init_m_s2=kt))
    assert e.vparams.thrust_id
    pl = Plant(kt, seed=seed, accel_sigma=0.3)
    hover = G / kt
    take_off(e, pl, hover, z_sp=-3.0, seconds=8.0)
    assert e.vert.mode == "thrust" and e.vert.id_open_us is not None
    b0 = e.state()[SBALT]
    sense = lossy_link(seed, lambda before, pl: pl.on_ground and before[1] > 1e-6)  # the stop's sample lost
    rows, t_contact = descend_onto_the_ground(e, pl, hover, sense, 12.0)
    before = [r for r in rows if t_contact - 2_000_000 < r[0] < t_contact]
    assert all(r[5] == "thrust" for r in before)
    assert e.vert.speed_errors == 1
    assert abs(e.state()[SBALT] - b0) < 0.1
    late = [r for r in rows if r[0] > t_contact + 10_000_000]
    assert max(abs(r[1]) for r in late) < 0.15
    assert max(r[4] for r in late) < hover - 0.05
    assert max(r[1] for r in rows) < 1.2
    assert e.vert.P[C][C] == 0.0 and all(e.vert.P[C][j] == 0.0 for j in range(VZ + 1))


def _filter_with_fit(kt_model: float, sigma_model: float, kt_fit: float, sigma_fit: float):
    from services.estimator.vertical import KT, VerticalFilter, VerticalParams

    v = VerticalFilter(VerticalParams())
    v.x[KT], v.P[KT][KT] = kt_model, sigma_model ** 2
    v.fit.x = [kt_fit, 1.7]
    v.fit.P = [[sigma_fit ** 2, 0.0], [0.0, 0.05 ** 2]]
    v.thrust_lag = 0.2
    v.mode = "thrust"
    return v, KT


def test_a_fit_a_few_percent_off_does_not_override_a_well_learnt_gain():
    # light and powerful on real PX4 SIH: the model's 49.3 (right), the fit's 50.5 +- 0.3, its regressor's
    # error unmodelled: handed over, the hold after the climb sat 8 cm off for 5 s
    v, KT = _filter_with_fit(49.3, 0.05, 50.5, 0.3)
    for k in range(300):
        v._check_gain_against_fit(k * 4000, 0.2)
    assert v.x[KT] == 49.3 and v.thrust_gain_identified == 0
    # ... but a gain learnt with a wrong drag (10 % off) still takes the fit's, with its honest variance
    v, KT = _filter_with_fit(18.2, 0.03, 20.0, 0.1)
    for k in range(300):
        v._check_gain_against_fit(k * 4000, 0.2)
    assert v.x[KT] == 20.0 and v.P[KT][KT] > v.fit.P[0][0]


def test_the_first_drag_handover_takes_the_fits_gain_however_close():
    # heavy and weak: the model's k_T, learnt with the configured drag, 14.5 +- 0.06; the fit's 14.1 +- 0.2
    v, KT = _filter_with_fit(14.5, 0.06, 14.1, 0.2)
    v._check_gain_against_fit(0, 0.7, first=True)
    assert v.x[KT] == 14.1


def test_the_fit_is_as_unsure_as_its_regressor():
    # the same samples, the strapdown speed 10x less sure: the fit's k_T variance grows
    from services.estimator.vertical import VerticalFilter, VerticalParams

    out = []
    for sd_var in (1e-4, 1e-2):
        v = VerticalFilter(VerticalParams())
        v.id_open_us = 0
        v._lock_seen = False
        v.strapdown.P[1][1] = sd_var
        for k in range(500):
            v.strapdown.P[1][1] = sd_var
            lag, w = 0.2 + 0.01 * math.sin(k * 0.05), 0.1 * math.cos(k * 0.03)
            v._fit_drag(k * 4000, 0.004, -(49.0 * lag + 1.7 * w), lag, w, True)
        out.append(v.fit.P[0][0])
    assert out[1] > 3.0 * out[0]
