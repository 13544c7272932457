"""The estimator core against the failures found in review: a PX4 reboot (its clock
restarts), IMU samples lost with the bridge's dt, sensors noisier than configured (altimeter gate
lock-out), a drifted vertical estimate forced back, and a hard touchdown clipping the
accelerometer. Pure: the filter, the bridge's HIGHRES_IMU converter and the batch sim, no I/O.

The sim flights feed the default model what the service feeds it: IMU, the barometer (the default
altimeter), PX4's status (armed, landed state) and the commanded thrust (the thrust model)."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from schemas.messages import (
    AttitudeSetpoint,
    BaroAltitude,
    GpsSample,
    GroundTruth,
    ImuSample,
    LocalPosition,
    VehicleStatus,
)
from services.estimator import models as M
from services.estimator.config import build_estimator_config
from services.estimator.convert import (
    estimator_state,
    feed_baro,
    feed_clock,
    feed_gps,
    feed_imu,
    feed_local_position,
    feed_setpoint,
    feed_status,
)
from services.estimator.ekf import DefaultEkf, make_ekf
from services.estimator.models import default_params
from services.px4 import mavlink as mav
from services.px4.clock import Px4Clock
from services.px4_bridge.mavlink.convert import ImuConverter

G = 9.80665


DT = 0.004


Z, VZ, BAZ, KT, BALT = 3, 4, 5, 12, 13  # default-model state indices


def static(e, t0_us, seconds, z=-1.0, seed=1, noise=1.0, accel_bias_z=0.0, alt_noise_m=0.01):
    """A vehicle at rest, level, IMU at 250 Hz from t0_us, altimeter every 5th sample at z."""
    r = random.Random(seed)
    t = t0_us
    flags = []
    for k in range(round(seconds / DT)):
        t += 4000
        if k % 5 == 0:
            e.altimeter(t, z + r.gauss(0, alt_noise_m))
        flags.append(e.imu(t, r.gauss(0, 0.05 * noise), r.gauss(0, 0.05 * noise),
                           -G + accel_bias_z + r.gauss(0, 0.05 * noise), r.gauss(0, 0.004 * noise),
                           r.gauss(0, 0.004 * noise), r.gauss(0, 0.004 * noise), DT, DT))
    return t, flags


def ready(model, t0_us=0, z=-1.0, status=None):
    """An initialised filter; ``status``: PX4's (armed, on_ground), told before the first sample."""
    e = make_ekf(model)
    if status is not None:
        e.vehicle_state(*status)
    e.altimeter(t0_us + 1, z)
    t, _ = static(e, t0_us, 1.0, z=z)
    assert e.initialised
    return e, t


def airborne(e):
    """PX4 says: armed, in the air (releases the default model's ground lock)."""
    e.vehicle_state(True, False)
    return e


def hover_on_thrust(e, t0_us, seconds, thrust=0.5, z=-1.0):
    """Level hover the thrust model explains exactly: the command in effect since t0, specific force
    -k_T thrust (the filter's own gain), altimeter every 5th sample."""
    kt = e.params.thrust_gain_init_m_s2
    t = t0_us
    for k in range(round(seconds / DT)):
        t += 4000
        e.thrust(t - 4000, thrust)
        if k % 5 == 0:
            e.altimeter(t, z)
        e.imu(t, 0.0, 0.0, -kt * thrust, 0.0, 0.0, 0.0, DT, DT)
    return t


def highres(enc, t_us):
    m = enc.highres_imu_encode(t_us, 0.0, 0.0, -G, 0.0, 0.0, 0.0, 0, 0, 0, 955.8, 0, 0.0, 25.0, 0x3F, 0)
    return mav.MAVLink(None, 245, 190).parse_buffer(m.pack(enc))[0]


def sim_hover(noise, seed, seconds=25.0, drop_at_s=None, baro_scale=1.0):
    """BatchSim (seeded): armed, climbs to 2 m on a PD on the truth and hovers; optionally cuts the
    thrust at drop_at_s (a free fall onto the ground). Returns the messages, with the commanded
    thrust as the controller publishes it (AttitudeSetpoint answering the sim's current sample)."""
    from services.sim.batch import BatchSim
    from services.sim.params import SimParams

    sim = BatchSim(seed=seed, noise=noise, boot_arming_delay_s=0.5,
                   outputs={"imu", "truth", "local_position", "baro", "gps", "status"},
                   params=SimParams(baro_noise_m=SimParams().baro_noise_m * baro_scale))
    msgs = sim.run_for(3.0)  # on the ground first, as before every flight
    sim.set_attitude_target((1.0, 0.0, 0.0, 0.0), thrust=0.0)
    assert sim.command("set_mode", mode="OFFBOARD")[0] == 0 and sim.command("arm")[0] == 0
    hover = sim.params.hover_thrust()
    while sim.time_s < seconds:
        tr = sim.truth
        z, vz = tr.position_ned_m[2], tr.velocity_ned_m_s[2]
        z_sp = max(-2.0, -0.5 * (sim.time_s - 3.0))
        thr = hover * (1.0 + 1.5 * (z - z_sp) + 1.2 * vz)
        if drop_at_s is not None and sim.time_s >= drop_at_s:
            thr = 0.0
        thr = min(max(thr, 0.0 if drop_at_s else 0.05), 0.95)
        sim.set_attitude_target((1.0, 0.0, 0.0, 0.0), thrust=thr)
        msgs.append(AttitudeSetpoint(t_us=sim.time_us, q_wxyz=(1.0, 0.0, 0.0, 0.0), thrust=thr,
                                     sample_t_us=sim.time_us))
        msgs += sim.step(10)
    return msgs


def run_default(msgs, altimeter="baro"):
    """The default model with the service's configuration for that altimeter, fed as the service
    feeds it (IMU, altimeter, GPS, status, commanded thrust). Returns the filter and rows (t_s, z,
    vz, true z, true vz, vertical mode)."""
    conf = build_estimator_config(altimeter=altimeter)
    e = make_ekf("default", conf.params)
    clock = Px4Clock()
    truth = {m.t_us: m for m in msgs if isinstance(m, GroundTruth)}
    rows = []
    for m in msgs:
        if isinstance(m, ImuSample):
            feed_clock(clock, m)
            feed_imu(e, m)
            tr = truth.get(m.t_us)
            if tr is not None and e.initialised:
                x = e.state()
                rows.append((m.t_us * 1e-6, x[Z], x[VZ], tr.position_ned_m[2], tr.velocity_ned_m_s[2], e.vert.mode))
        elif isinstance(m, LocalPosition) and altimeter == "local_position":
            feed_local_position(e, m)
        elif isinstance(m, BaroAltitude) and altimeter == "baro":
            feed_baro(e, m)
        elif isinstance(m, GpsSample):
            feed_gps(e, m)
        elif isinstance(m, VehicleStatus):
            feed_status(e, m)
        elif isinstance(m, AttitudeSetpoint):
            feed_setpoint(e, m, clock)
    return e, rows


def rms(v):
    return math.sqrt(np.mean(np.square(v)))


@pytest.mark.parametrize("model", M.MODELS)
def test_px4_reboot_reinitialises_on_the_new_clock(model):
    # PX4 up for a minute, disarmed on the ground
    e, t = ready(model, t0_us=60_000_000, z=-5.0, status=(False, True))
    e.altimeter(t + 1000, -5.0)  # queued on the old clock, never consumed
    # PX4 reboots: its clock starts again near zero; the vehicle now sits at z = -1 (new origin)
    t2, flags = static(e, 0, 1.0, z=-1.0)
    # before: every sample rejected as out of order until the new clock passed the old one
    assert sum(1 for f in flags if f & M.REJECT_ORDER) == 1  # only the first one (confirmation)
    assert e.initialised and e.initialisations == 2
    assert e.t_us == t2 and e.time_since_alt_s() < 0.05
    # the old clock's queued z = -5 was dropped: the new clock's altimeter reads -1 (for the default
    # model, never armed, still held on the take-off ground: z = 0 and that reading is the altimeter's
    # offset)
    x = e.state()
    if model == "seed":
        assert x[Z] == pytest.approx(-1.0, abs=0.05)
    else:
        assert x[Z] == pytest.approx(0.0, abs=0.05) and x[BALT] == pytest.approx(-1.0, abs=0.05)
    assert e.clock_resets == 1 and e.rejected_imu["out_of_order"] == 1
    h = e.health()
    assert h["healthy"] and h["clock_resets"] == 1
    assert estimator_state(e, t2).health.clock_resets == 1  # published in EstimatorHealth
    if model == "default":
        assert e.vert.ground_lock


def test_px4_reboot_without_status_takes_the_new_altimeter_as_height():
    """No status: nothing holds the default model on the ground; after the reboot the new clock's
    altimeter reading is the height (its origin the ground), the old clock's queued one dropped."""
    e, t = ready("default", t0_us=60_000_000, z=-5.0)
    e.altimeter(t + 1000, -5.0)
    static(e, 0, 1.0, z=-1.0)
    assert e.clock_resets == 1 and e.initialisations == 2 and not e.vert.ground_lock
    assert e.state()[Z] == pytest.approx(-1.0, abs=0.05) and e.state()[BALT] == pytest.approx(0.0, abs=0.05)


@pytest.mark.parametrize("model", M.MODELS)
def test_one_stale_imu_sample_is_rejected_not_taken_for_a_reboot(model):
    e, t = ready(model, t0_us=60_000_000)
    steps = e.imu_steps
    assert e.imu(1000, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT) == M.REJECT_ORDER
    assert e.imu(t + 4000, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT) == M.OK
    assert e.clock_resets == 0 and e.initialised and e.imu_steps == steps + 1


def test_thrust_model_works_again_after_a_px4_reboot():
    """The thrust-command buffer holds PX4 times: after a reboot (the clock restarts) the new
    commands, far older than the buffered ones, are on the new clock and must be taken."""
    e = airborne(make_ekf("default"))
    e.altimeter(60_000_001, -1.0)
    hover_on_thrust(e, 60_000_000, 2.0)
    assert e.vert.mode == "thrust"
    hover_on_thrust(e, 0, 2.0)  # PX4 rebooted (its clock restarts), still commanded by us
    assert e.clock_resets == 1 and e.initialised
    assert e.vert.mode == "thrust"


def test_altimeter_from_before_the_reboot_does_not_lock_out_the_new_clock():
    e, t = ready("default", t0_us=60_000_000)
    static(e, 0, 0.2)  # reboot detected on the IMU stream
    # a late altimeter sample from the old clock: rejected, so the new clock's samples still count
    assert e.altimeter(t + 8000, -1.0) == M.REJECT_ORDER
    n = e.alt_updates
    static(e, 200_000, 0.5)
    assert e.alt_updates > n + 10 and e.health()["healthy"]
    assert e.clock_resets == 1 and e.rejected_alt["ahead_of_imu"] == 1


@pytest.mark.parametrize("model", M.MODELS)
def test_lost_imu_samples_from_the_bridge_are_a_gap_not_an_invalid_dt(model):
    enc = mav.MAVLink(None, 1, 1)
    conv = ImuConverter(nominal_dt_s=0.004)
    e = make_ekf(model)
    ref = make_ekf(model)
    lost = set(range(400, 450))  # 200 ms of HIGHRES_IMU lost on the link
    P_before = None
    sample_after = None
    for k in range(600):
        t = 10_000 + k * 4000
        if k % 5 == 0:
            e.altimeter(t, -1.0)
            ref.altimeter(t, -1.0)
        if k in lost:
            continue
        s = conv.convert(highres(enc, t), rx_us=0)
        if k == 399:
            P_before = np.diag(e.covariance_matrix()).copy()
        if k == 450:
            sample_after = s
            x_before = e.state()
            f = feed_imu(e, s)
            P_after = np.diag(e.covariance_matrix())
        else:
            feed_imu(e, s)
        if k < 400:
            feed_imu(ref, s)
    assert sample_after.accel_dt_s == pytest.approx(0.204)  # the bridge's dt spans the loss
    assert f & M.GAP and not f & M.DT_INVALID  # flagged as a gap, and used (published)
    assert e.imu_gaps == 1 and e.rejected_imu["dt_invalid"] == 0
    assert e.health()["imu_gaps"] == 1
    assert e.state()[3] == pytest.approx(x_before[3], abs=0.01)
    # the lost time is in the covariance (compared with just before the gap; the updates on this very
    # sample shrink z and the yaw rate again): vz, and for the default model roll and pitch too (the
    # unknown rates of the lost samples; the seed grows by its own small Q only)
    for i in (0, 1, 4) if model == "default" else (4,):
        assert P_after[i] > P_before[i] * 1.2, (i, P_after[i], P_before[i])
    assert e.initialised and e.imu_steps > ref.imu_steps


def test_gap_growth_matches_the_lost_time_and_moves_z_with_vz():
    prm = default_params("default")
    e = airborne(DefaultEkf(prm))  # in flight, accel mode (no thrust command)
    P0 = np.diag([1e-4] * 15)
    x0 = [0.0] * 15
    x0[Z], x0[VZ], x0[KT] = -2.0, -1.0, prm.thrust_gain_init_m_s2
    e.set_state(x0, P0.tolist(), t_us=1_000_000)  # climbing at 1 m/s
    T = 0.2
    f = e.imu(1_000_000 + 200_000, 0.0, 0.0, -G, 0.0, 0.0, 0.0, T, T)  # dt = the gap (bridge)
    assert f & M.GAP and not f & M.DT_INVALID
    x, P = e.state(), np.array(e.covariance_matrix())
    assert x[3] == pytest.approx(-2.0 - 1.0 * T, abs=1e-3)  # z moved with vz over the gap
    assert P[4, 4] >= (prm.gap_accel_sigma_m_s2 * T) ** 2  # unknown acceleration over T
    assert P[0, 0] >= 0.5 * (prm.gap_rate_sigma_rad_s * T) ** 2  # unknown rates (after the accel update)
    assert np.all(np.linalg.eigvalsh(P) > 0)


@pytest.mark.parametrize("model", M.MODELS)
def test_gap_longer_than_max_gap_reinitialises(model):
    e, t = ready(model)
    f = e.imu(t + 3_000_000, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT)  # 3 s without IMU
    assert f & M.GAP and f & M.NOT_INITIALISED
    assert e.gap_reinits == 1 and not e.initialised
    static(e, t + 3_000_000, 0.5)
    assert e.initialised and e.initialisations == 2


@pytest.mark.parametrize("model", M.MODELS)
def test_gap_then_a_bad_dt_is_counted_as_both(model):
    e, t = ready(model)
    x0 = e.state()
    f = e.imu(t + 200_000, 0.0, 0.0, -G, 0.0, 0.0, 0.0, 0.0, DT)
    assert f & M.GAP and f & M.DT_INVALID
    assert e.imu_gaps == 1 and e.rejected_imu["dt_invalid"] == 1
    assert e.state()[:3] == x0[:3]  # not propagated


@pytest.mark.parametrize("seed", [1, 4])
def test_three_times_the_baro_noise_does_not_lock_the_altimeter_out(seed):
    """The barometer 3x noisier than the filter is configured for (on top of SIH's IMU noise).
    Before (a fixed chi-square gate on the configured noise): the gate rejected most samples, vz
    drifted to ~0.5-1 m/s while hovering and z jumped at every forced re-acceptance. The default
    model has no altimeter noise adaptation any more: its 5-sigma gate rejects the tail of the 3x
    noise (~10 %) but never for long, and no sample is taken as an altimeter jump."""
    e, rows = run_default(sim_hover(1.0, seed, baro_scale=3.0))
    vz_err = [r[2] - r[4] for r in rows if r[0] > 2.0]
    z_err = [r[1] - r[3] for r in rows if r[0] > 2.0]
    assert rms(vz_err) < 0.05
    assert max(abs(v) for v in vz_err) < 0.25
    assert rms(z_err) < 0.09  # a 20 cm baro at 10 Hz
    assert max(abs(v) for v in z_err) < 0.25
    assert e.vert.alt_jumps == 0
    assert 0 < e.alt_gated < 0.15 * e.alt_updates
    # hovering on our commands: the thrust model carries the vertical channel
    hover = [r for r in rows if r[0] > 8.0]
    assert sum(r[5] == "thrust" for r in hover) > 0.9 * len(hover)


def test_nominal_noise_hover_is_accurate_and_never_gated():
    """The sim's nominal noise: the thrust model on, no gated altimeter sample, small errors."""
    e, rows = run_default(sim_hover(1.0, 2))
    assert e.alt_gated == 0 and e.vert.alt_jumps == 0
    assert rms([r[2] - r[4] for r in rows if r[0] > 2.0]) < 0.03
    assert rms([r[1] - r[3] for r in rows if r[0] > 2.0]) < 0.03
    from services.sim.params import SimParams

    sp = SimParams()
    assert not e.vert.ground_lock
    assert e.state()[KT] == pytest.approx(4 * sp.max_thrust_n / sp.mass_kg, rel=0.02)  # learnt the sim's gain


def test_forced_reacceptance_reopens_vz():
    """An accelerometer z bias step of 0.5 m/s^2 (far outside the bias random walk) in accel mode,
    with a small vz process noise (so the altimeter disagreement is gated rather than absorbed):
    gated for alt_jump_s, then z and vz are reopened and the altimeter fused (an altimeter jump,
    flagged FORCED, counted); the bias is then learnt from the altimeter. Before: only the z
    variance was widened, so z jumped back, vz stayed wrong and the gate closed again, about once a
    second, for ever."""
    e = make_ekf("default", default_params("default", accel_noise_m_s2_rt_hz=0.004))
    e.vehicle_state(False, True)
    e.altimeter(1, -1.0)
    t, _ = static(e, 0, 5.0)  # held on the ground: the altimeter's -1 m is its offset
    airborne(e)
    t, _ = static(e, t, 5.0)
    assert e.vert.mode == "accel" and e.vert.alt_jumps == 0
    t, flags = static(e, t, 30.0, accel_bias_z=0.5, seed=2)
    forced = sum(1 for f in flags if f & M.FORCED)
    assert 1 <= e.vert.alt_jumps == forced <= 2
    assert e.state()[BAZ] == pytest.approx(0.5, abs=0.05)  # the bias state took the step
    # the last 10 s: back to normal (no forced re-acceptance, at most the odd gated sample, small errors)
    tail = [f for f in flags[-round(10.0 / DT):] if f & (M.ALT_FUSED | M.ALT_GATED)]
    assert not any(f & M.FORCED for f in tail)
    assert sum(1 for f in tail if f & M.ALT_GATED) <= 2
    assert abs(e.state()[Z]) < 0.03 and abs(e.state()[VZ]) < 0.03
    assert e.state()[BALT] == pytest.approx(-1.0, abs=0.03)  # the step was not taken as an origin step


def test_forced_altimeter_reacceptance_is_counted_in_health():
    e = make_ekf("default", default_params("default", accel_noise_m_s2_rt_hz=0.004))
    e.vehicle_state(False, True)
    e.altimeter(1, -1.0)
    t, _ = static(e, 0, 5.0)
    airborne(e)
    t, flags = static(e, t, 15.0, accel_bias_z=0.5, seed=2)
    forced = sum(1 for f in flags if f & M.FORCED)
    assert forced >= 1
    assert e.forced["alt"] == forced and e.health()["gated"]["alt_forced"] == forced


def test_hard_touchdown_with_a_clipped_accelerometer_is_pulled_back_by_the_altimeter():
    """A free fall from 2 m onto the ground: the impact (mean specific force over the 4 ms IMU
    interval, ~100+ g) clips the accelerometer at 16 g, so most of the velocity change is missing
    from the IMU data. Before: vz stayed at the impact speed, the altimeter was gated and the
    estimate ran metres below ground. (The thrust command is 0 from the drop: accel mode.)"""
    msgs = sim_hover(1.0, 2, seconds=14.0, drop_at_s=10.0)
    e, rows = run_default(msgs)
    impact = next(r[0] for r in rows if r[0] > 10.0 and r[3] >= 0.0)
    assert any(m.accel_clipping for m in msgs if isinstance(m, ImuSample) and m.t_us * 1e-6 >= 10.0)
    after = [r for r in rows if r[0] >= impact]
    assert all(r[5] == "accel" for r in after)
    # until the next baro sample (10 Hz, as PX4 streams SIH's baro) nothing tells the filter the
    # fall stopped: at most one baro interval at the impact speed below the ground (z down)
    impact_speed = max(r[4] for r in rows if r[0] < impact)
    assert max(r[1] for r in after) < impact_speed * 0.1 + 0.15
    # back on the ground within half a second, to the barometer's noise (6.6 cm per sample)
    settled = [r for r in after if r[0] > impact + 0.5]
    assert max(abs(r[1]) for r in settled) < 0.1 and max(abs(r[2]) for r in settled) < 0.15
    assert e.vert.alt_jumps == 0


def test_accelerometer_at_its_range_counts_as_clipped_without_the_flag():
    """HIGHRES_IMU (the bridge) carries no clipping flag: a sample at the IMU's range is treated as
    clipped (accel update skipped, vz opened up)."""
    e = airborne(DefaultEkf())
    x = [0.0] * 15
    x[Z], x[VZ], x[KT] = -1.0, 3.0, e.params.thrust_gain_init_m_s2
    e.set_state(x, np.diag([1e-4] * 15).tolist(), t_us=1000)
    f = e.imu(5000, 0.0, 0.0, -16 * G, 0.0, 0.0, 0.0, DT, DT)
    assert f & M.ACCEL_SKIPPED
    assert e.covariance_matrix()[VZ][VZ] > 0.5 * 3.0 ** 2  # vz uncertain by about the speed it had
