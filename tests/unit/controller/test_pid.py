"""PID unit behaviour: terms, windup, saturation, derivative kick, filtering, reset, bad input."""

from __future__ import annotations

import math

import pytest

from services.controller.pid import PID


def test_proportional_integral_derivative_terms_by_hand():
    pid = PID(kp=2.0, ki=0.5, kd=0.1)
    u1 = pid.update(setpoint=1.0, measurement=0.0, dt=0.1)
    # p = 2*1, i = 0.5*1*0.1, d = 0 on the first sample (no history)
    assert u1 == pytest.approx(2.0 + 0.05)
    u2 = pid.update(setpoint=1.0, measurement=0.2, dt=0.1)
    # p = 2*0.8, i = 0.05 + 0.5*0.8*0.1, d = -0.1 * (0.2-0)/0.1
    assert u2 == pytest.approx(1.6 + 0.09 - 0.2)
    assert pid.terms.d == pytest.approx(-0.2)


def test_no_derivative_kick_on_setpoint_step():
    pid = PID(kp=0.0, ki=0.0, kd=1.0)
    for _ in range(10):
        pid.update(0.0, 0.0, 0.01)
    u = pid.update(setpoint=100.0, measurement=0.0, dt=0.01)  # a big setpoint step
    assert u == 0.0
    assert pid.terms.d == 0.0
    # a measurement change does produce a derivative, opposing the motion
    u = pid.update(setpoint=100.0, measurement=0.01, dt=0.01)
    assert u == pytest.approx(-1.0)


def test_derivative_low_pass_attenuates_noise():
    raw = PID(kp=0.0, kd=1.0)
    filt = PID(kp=0.0, kd=1.0, d_tau_s=0.05)
    peaks_raw, peaks_filt = [], []
    for k in range(200):
        meas = 0.001 * (1 if k % 2 else -1)  # alternating noise at Nyquist
        peaks_raw.append(abs(raw.update(0.0, meas, 0.004)))
        peaks_filt.append(abs(filt.update(0.0, meas, 0.004)))
    assert max(peaks_filt[50:]) < 0.2 * max(peaks_raw[50:])
    # and a ramp is still differentiated correctly once the filter settled
    for k in range(200):
        filt.update(0.0, 0.01 * k * 0.004, 0.004)
    assert filt.terms.d == pytest.approx(-0.01, rel=0.05)


def test_output_limits_and_saturation_flag():
    pid = PID(kp=10.0, out_min=-1.0, out_max=1.0)
    assert pid.update(1.0, 0.0, 0.01) == 1.0
    assert pid.terms.saturated == 1
    assert pid.update(-1.0, 0.0, 0.01) == -1.0
    assert pid.terms.saturated == -1
    assert pid.update(0.05, 0.0, 0.01) == pytest.approx(0.5)
    assert pid.terms.saturated == 0


def test_anti_windup_integrator_does_not_grow_while_saturated():
    pid = PID(kp=1.0, ki=1.0, out_min=-1.0, out_max=1.0)
    for _ in range(1000):  # 10 s of a large error that saturates the output
        pid.update(5.0, 0.0, 0.01)
    assert pid.integral < 0.05
    # error reverses: the output leaves saturation immediately (no windup to unwind)
    u = pid.update(-0.5, 0.0, 0.01)
    assert u < 0


def test_without_anti_windup_the_same_integrator_would_have_grown():
    # the same run with no output limits shows what the limits prevent
    pid = PID(kp=1.0, ki=1.0)
    for _ in range(1000):
        pid.update(5.0, 0.0, 0.01)
    assert pid.integral > 40


def test_integrator_unwinds_from_saturation_side():
    pid = PID(kp=0.1, ki=1.0, out_min=-1.0, out_max=1.0)
    pid.reset(integral=0.95)
    # error pushing back inside the limits integrates even though the output is at the limit
    pid.update(-0.1, 0.0, 0.1)
    assert pid.integral == pytest.approx(0.94)


def test_integrator_clamp_and_hold():
    pid = PID(kp=0.0, ki=1.0, i_limit=0.3)
    for _ in range(100):
        pid.update(1.0, 0.0, 0.1)
    assert pid.integral == pytest.approx(0.3)
    pid.reset()
    pid.update(1.0, 0.0, 0.1, hold_integrator=True)
    assert pid.integral == 0.0
    assert not pid.terms.integrating


def test_reset_forgets_history_and_avoids_kick():
    pid = PID(kp=1.0, ki=1.0, kd=1.0)
    for k in range(50):
        pid.update(1.0, 0.01 * k, 0.01)
    pid.reset(measurement=5.0)
    assert pid.integral == 0.0
    u = pid.update(5.0, 5.0, 0.01)
    assert u == 0.0  # no derivative from the jump 0.49 -> 5.0


def test_bad_dt_neither_integrates_nor_differentiates():
    pid = PID(kp=1.0, ki=1.0, kd=1.0)
    pid.update(0.0, 0.0, 0.01)
    for dt in (0.0, -0.01, math.nan, math.inf):
        u = pid.update(1.0, 0.5, dt)
        assert u == pytest.approx(0.5)
        assert pid.integral == 0.0


def test_non_finite_input_raises_clear_error():
    pid = PID(kp=1.0)
    with pytest.raises(ValueError, match="not finite"):
        pid.update(math.nan, 0.0, 0.01)
    with pytest.raises(ValueError, match="kp"):
        PID(kp=-1.0)
    with pytest.raises(ValueError, match="out_min"):
        PID(kp=1.0, out_min=1.0, out_max=0.0)


def test_transfer_integral_moves_output_units():
    pid = PID(kp=0.0, ki=1.0)
    pid.update(1.0, 0.0, 0.5)
    pid.transfer_integral(0.2)
    assert pid.integral == pytest.approx(0.3)
