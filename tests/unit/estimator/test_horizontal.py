"""The estimator's horizontal channel (services/estimator/horizontal.py): north/east position and
velocity, external acceleration and wind, judged on the socket-free sim's ground truth.

The flights are PX4-flown (OFFBOARD position setpoints on PX4's own estimate), so the vehicle's
motion does not depend on the estimator under test; the estimator is fed as the service feeds it
(``services.estimator.convert``), and its output compared with the truth at the same sample time.
The numbers the assertions leave room for were measured on these flights (README "Horizontal
channel"): hover 3.5-4.5 cm position / 3-4 cm/s velocity RMS, the 5 m/s wind within ~0.2 m/s
(magnitude; the EKF heading error turns its direction), a 10 s GPS loss 0.6-1.6 m.
"""

from __future__ import annotations

import functools
import math

import msgspec
import pytest

from schemas.messages import (
    BaroAltitude,
    EstimatorState,
    GpsSample,
    GroundTruth,
    ImuSample,
    Px4Attitude,
    VehicleStatus,
)
from services.estimator.convert import (
    estimator_state,
    feed_attitude,
    feed_baro,
    feed_gps,
    feed_imu,
    feed_message,
    feed_status,
)
from services.estimator.ekf import make_ekf
from services.estimator.horizontal import HorizontalFilter, HorizontalParams, ned_from_geodetic
from services.estimator.models import default_params, horizontal_params
from services.sim.batch import BatchSim
from services.sim.params import SimParams
from services.sim.sensors import ned_to_geodetic

HOME = (SimParams().px4["SIH_LOC_LAT0"], SimParams().px4["SIH_LOC_LON0"])
DLAT_5M = math.degrees(5.0 / 6371000.0)  # 5 m north in latitude


# --- flights and replays ------------------------------------------------------------------------


def _hold_then_move(t: float) -> tuple[float, float, float]:
    if t < 22.0:
        return (0.0, 0.0, -3.0)
    if t < 30.0:
        return (3.0, 2.0, -3.0)
    return (3.0, 2.0, -3.0)


@functools.lru_cache(maxsize=4)
def flight(seed: int = 2, wind: tuple[float, float, float] = (0.0, 0.0, 0.0), gust: float = 0.0,
           seconds: float = 34.0, move: bool = True) -> tuple:
    """A PX4-flown flight: take-off to 3 m, hold, (a 3.6 m move north-east at 22 s), hold; every
    message the estimator reads, and the ground truth."""
    sim = BatchSim(params=SimParams(wind_ned_m_s=wind, gust_std_m_s=gust), seed=seed, boot_arming_delay_s=0.2,
                   outputs={"imu", "baro", "gps", "attitude", "status", "truth"})
    msgs = list(sim.run_for(0.5))
    sp = (0.0, 0.0, -3.0)
    sim.set_position_target(*sp)
    assert sim.command("set_mode", mode="OFFBOARD")[0] == 0
    assert sim.command("arm")[0] == 0
    while sim.time_s < seconds:
        if move:
            sp = _hold_then_move(sim.time_s)
        sim.set_position_target(*sp)
        msgs += sim.step(20)
    return tuple(msgs)


def replay(msgs, gps_edit=None, **params):
    """Feed the flight to a default-model EKF as the service does. ``gps_edit(m)`` -> GpsSample or
    None (dropped). Returns (ekf, rows): rows of (t_s, est x, y, vx, vy, wind x, wind y, ext x, ext
    y, truth x, y, vx, vy, on_ground, pos_std, valid, coasting_s), estimate in truth's frame."""
    ekf = make_ekf("default", default_params("default", **params))
    hz = ekf.horizontal
    rows = []
    t_imu = -1
    for m in msgs:
        if isinstance(m, ImuSample):
            feed_imu(ekf, m)
            t_imu = m.t_us
        elif isinstance(m, GroundTruth):
            if m.t_us == t_imu and hz.initialised:
                x, y, vx, vy, ex, ey, wx, wy = hz.output()
                p, v = m.position_ned_m, m.velocity_ned_m_s
                rows.append([m.t_us * 1e-6, x, y, vx, vy, wx, wy, ex, ey, p[0], p[1], v[0], v[1], m.on_ground,
                             hz.pos_std_m(), hz.valid(), hz.coasting_s()])
        elif isinstance(m, BaroAltitude):
            feed_baro(ekf, m)
        elif isinstance(m, GpsSample):
            m = gps_edit(m) if gps_edit is not None else m
            if m is not None:
                feed_gps(ekf, m)
        elif isinstance(m, Px4Attitude):
            feed_attitude(ekf, m)
        elif isinstance(m, VehicleStatus):
            feed_status(ekf, m)
    on, oe = ned_from_geodetic(*HOME, *hz.origin)  # the estimate's origin (its first fix) in truth's frame
    for r in rows:
        r[1] += on
        r[2] += oe
    return ekf, rows


def rms(xs) -> float:
    xs = list(xs)
    return math.sqrt(math.fsum(x * x for x in xs) / len(xs))


def airborne(rows, after_s: float = 8.0, until_s: float = math.inf):
    """Rows from ``after_s`` after the take-off until ``until_s`` (sim time)."""
    t_off = next(r[0] for r in rows if not r[13])
    return [r for r in rows if r[0] >= t_off + after_s and r[0] < until_s and not r[13]]


def pos_err(r) -> float:
    return math.hypot(r[1] - r[9], r[2] - r[10])


@functools.lru_cache(maxsize=2)
def calm_replay():
    return replay(flight())


# --- the projection ------------------------------------------------------------------------------


@pytest.mark.parametrize("north,east", [(0.0, 0.0), (12.3, -4.5), (-3000.0, 7000.0), (10000.0, 10000.0)])
def test_projection_is_the_inverse_of_px4s(north, east):
    lat, lon, _ = ned_to_geodetic(*HOME, 0.0, north, east, 0.0)
    n, e = ned_from_geodetic(*HOME, lat, lon)
    assert n == pytest.approx(north, abs=1e-6) and e == pytest.approx(east, abs=1e-6)


# --- accuracy in flight -------------------------------------------------------------------------------


def test_hover_position_and_velocity_against_truth():
    _ekf, rows = calm_replay()
    hold = airborne(rows, until_s=22.0)
    assert len(hold) > 600  # truth and estimate compared at 50 Hz
    # measured: 3.8 / 3.7 cm, 3.4 / 3.2 cm/s per axis (the GPS alone: 20 cm, 6-8 cm/s white)
    assert rms(r[1] - r[9] for r in hold) < 0.07
    assert rms(r[2] - r[10] for r in hold) < 0.07
    assert rms(r[3] - r[11] for r in hold) < 0.05
    assert rms(r[4] - r[12] for r in hold) < 0.05
    assert all(r[15] for r in hold)  # valid throughout
    # no wind: the wind estimate stays near 0
    assert abs(sum(r[5] for r in hold) / len(hold)) < 0.15 and abs(sum(r[6] for r in hold) / len(hold)) < 0.15


def test_a_move_is_tracked():
    ekf, rows = calm_replay()
    move = [r for r in airborne(rows) if 22.0 <= r[0] < 30.0]
    assert max(math.hypot(r[11], r[12]) for r in move) > 0.8  # it did move (3.6 m)
    assert rms(pos_err(r) for r in move) < 0.12
    assert rms(math.hypot(r[3] - r[11], r[4] - r[12]) for r in move) < 0.12
    assert max(pos_err(r) for r in move) < 0.3
    end = rows[-1]
    assert end[9] == pytest.approx(3.0, abs=0.6) and pos_err(end) < 0.15
    h = ekf.horizontal.health()
    assert h["gps_resets"] == 0 and h["gps_rejected"]["jump"] <= 2  # a 99.9 % gate: ~0.1 % of ~270 fixes


def test_the_ekfs_roll_pitch_and_vertical_are_unchanged_by_the_horizontal_channel():
    msgs = flight()
    with_h = make_ekf("default")
    without = make_ekf("default", default_params("default", horizontal=False))
    assert without.horizontal is None
    for m in msgs:
        for e in (with_h, without):
            feed_message(e, m)
        if isinstance(m, ImuSample) and with_h.initialised:
            assert with_h.state() == without.state()
            assert with_h.heading_rad == without.heading_rad
    assert with_h.covariance() == without.covariance()


# --- GPS faults --------------------------------------------------------------------------------------


def test_a_5m_gps_jump_is_rejected_and_counted():
    def jump(m):  # 1 s of fixes 5 m north
        return msgspec.structs.replace(m, lat_deg=m.lat_deg + DLAT_5M) if 15.0 <= m.t_us * 1e-6 < 16.0 else m

    ekf, rows = replay(flight(), gps_edit=jump)
    h = ekf.horizontal.health()
    assert h["gps_rejected"]["jump"] >= 8  # every fix of that second (8 Hz)
    assert h["gps_resets"] == 0
    around = [r for r in rows if 14.0 <= r[0] < 18.0]
    assert max(pos_err(r) for r in around) < 0.2  # the estimate did not follow it


def test_a_gps_that_stays_moved_is_re_anchored_on():
    def moved(m):  # from 15 s on, every fix 5 m north (the GPS really moved, or its origin did)
        return msgspec.structs.replace(m, lat_deg=m.lat_deg + DLAT_5M) if m.t_us * 1e-6 >= 15.0 else m

    ekf, rows = replay(flight(), gps_edit=moved)
    h = ekf.horizontal.health()
    assert h["gps_resets"] == 1
    assert 20 <= h["gps_rejected"]["jump"] <= 30  # gps_reset_s (3 s) of 8 Hz fixes, then re-anchored
    late = [r for r in rows if r[0] > 20.0]
    # it follows the GPS again: 5 m north of the truth, within the hover's accuracy
    assert rms(r[1] - r[9] - 5.0 for r in late) < 0.1 and rms(r[2] - r[10] for r in late) < 0.1


def test_gps_loss_coasts_within_the_bound_and_recovers():
    lost = (12.0, 22.0)

    def drop(m):
        return None if lost[0] <= m.t_us * 1e-6 < lost[1] else m

    ekf, rows = replay(flight(), gps_edit=drop)
    p = ekf.horizontal.p
    during = [r for r in rows if lost[0] <= r[0] < lost[1]]
    end = during[-1]
    assert end[16] == pytest.approx(10.0, abs=0.2)  # coasting_s since the last fused fix
    # the drift after 10 s: measured 0.6-1.6 m on the sim's flights (hover, moves, 2-5 m/s wind);
    # the stated bound is valid_pos_std_m (2 m), which the covariance honestly exceeds first
    assert max(pos_err(r) for r in during) < p.valid_pos_std_m
    assert end[14] > pos_err(end)  # pos_std_m covers the actual drift
    assert during[0][14] < end[14]  # and grows while coasting
    back = [r for r in rows if r[0] >= lost[1]]
    t_ok = next(r[0] for r in back if pos_err(r) < 0.3 and r[16] < 0.2)
    assert t_ok - lost[1] < 3.0  # recovered within a few seconds (measured: < 0.3 s)
    assert all(pos_err(r) < 0.3 for r in back if r[0] > t_ok + 1.0)
    assert all(r[15] for r in back if r[0] > t_ok)
    assert ekf.horizontal.health()["gps_resets"] == 0


def test_a_long_gps_loss_is_no_longer_valid():
    def drop(m):
        return None if m.t_us * 1e-6 >= 12.0 else m

    _ekf, rows = replay(flight(), gps_edit=drop, horiz_valid_pos_std_m=100.0, horiz_max_coast_s=8.0)
    assert all(r[15] for r in rows if 9.0 < r[0] < 19.9)
    assert not any(r[15] for r in rows if r[0] > 20.1)  # coasting beyond max_coast_s
    ekf2, rows2 = replay(flight(), gps_edit=drop)  # the default bounds: pos_std_m 2 m first
    inval = next(r for r in rows2 if r[0] > 12.0 and not r[15])
    assert inval[14] >= 2.0 and inval[16] < ekf2.horizontal.p.max_coast_s


# --- wind ----------------------------------------------------------------------------------------------


def test_a_wandering_accelerometer_bias_barely_moves_the_external_acceleration():
    """PX4's HIGHRES_IMU is the IMU minus EKF2's accelerometer bias estimate, which wanders (real PX4
    SIH: 2-3x the white noise's level over 5 s on body y): the drag measurement's density is set
    for that, so a slow wander of the body-y reading leaks into e (fed forward by the controller as
    a force) by a quarter, not a half (the white noise's density, 0.107: measured 51 %), and the
    position and velocity are not moved."""
    calm_flight = flight()

    def wander(m):
        ax, ay, az = m.accel_m_s2
        b = 0.1 * math.sin(2.0 * math.pi * m.t_us * 1e-6 / 10.0)  # 0.1 m/s^2, a 10 s period
        return msgspec.structs.replace(m, accel_m_s2=(ax, ay + b, az))

    biased = tuple(wander(m) if isinstance(m, ImuSample) else m for m in calm_flight)
    _, clean_rows = calm_replay()
    _, rows = replay(biased)
    clean, hold = airborne(clean_rows, until_s=22.0), airborne(rows, until_s=22.0)
    assert len(hold) == len(clean) > 600
    # the filter's response to the wander alone (same flight, same noise): measured 0.016 m/s^2 of
    # the 0.071 m/s^2 RMS injected
    leak = rms(math.hypot(b[7] - a[7], b[8] - a[8]) for a, b in zip(clean, hold, strict=True))
    assert leak < 0.35 * 0.1 / math.sqrt(2.0)
    assert rms(math.hypot(b[1] - a[1], b[2] - a[2]) for a, b in zip(clean, hold, strict=True)) < 0.005
    assert rms(math.hypot(b[3] - a[3], b[4] - a[4]) for a, b in zip(clean, hold, strict=True)) < 0.005


def test_steady_wind_and_its_force_are_estimated():
    wind = (5.0, 0.0, 0.0)
    ekf, rows = replay(flight(seed=5, wind=wind, move=False, seconds=30.0))
    hold = airborne(rows, after_s=10.0)
    wn = sum(r[5] for r in hold) / len(hold)
    we = sum(r[6] for r in hold) / len(hold)
    # the wind's size to within ~0.2 m/s (measured 5.05), its direction to within the EKF's heading
    # error (the heading turns the measured drag: measured 0.2 m/s across it, 2.3 deg)
    assert math.hypot(wn, we) == pytest.approx(5.0, abs=0.3)
    assert math.degrees(abs(math.atan2(we, wn))) < 6.0
    # the external acceleration is the drag on the air-relative velocity: c (wind - v), c = 1/s
    c = ekf.horizontal.drag_xy_1_s
    assert c == default_params("default").drag_coeff_1_s and not ekf.horizontal.drag_xy_learnt
    en = sum(r[7] for r in hold) / len(hold)
    assert en == pytest.approx(c * (5.0 - sum(r[11] for r in hold) / len(hold)), abs=0.3)
    # and the hold stays as good as in calm air
    assert rms(pos_err(r) for r in hold) < 0.1
    assert rms(math.hypot(r[3] - r[11], r[4] - r[12]) for r in hold) < 0.1


def test_gusty_wind_is_tracked():
    ekf, rows = replay(flight(seed=6, wind=(3.0, -4.0, 0.0), gust=0.5, move=False, seconds=30.0))
    hold = airborne(rows, after_s=10.0)
    # measured 5.3 / 4.7 cm, 7-8 cm/s: e's random walk adapts to the gusts from the GPS velocity
    assert rms(pos_err(r) for r in hold) < 0.12
    assert rms(math.hypot(r[3] - r[11], r[4] - r[12]) for r in hold) < 0.15
    assert ekf.horizontal.ext_rw_scale > 1.0
    wn = sum(r[5] for r in hold) / len(hold)
    we = sum(r[6] for r in hold) / len(hold)
    assert math.hypot(wn, we) == pytest.approx(5.0, abs=0.6)


def test_no_wind_on_the_ground():
    ekf, _rows = calm_replay()
    first = make_ekf("default")
    for m in flight():
        feed_message(first, m)
        if isinstance(m, VehicleStatus) and m.armed:
            break
    out = first.horizontal.output()
    assert first.horizontal.initialised and math.isnan(out[6]) and math.isnan(out[7])  # before the take-off
    assert math.isfinite(ekf.horizontal.output()[6])


# --- inputs the core must survive -----------------------------------------------------------------------


def core(**kw) -> HorizontalFilter:
    return HorizontalFilter(HorizontalParams(**kw))


def hover(hz: HorizontalFilter, t_us: int, n: int, gps_every: int = 32, lat=HOME[0], lon=HOME[1]) -> int:
    """n IMU samples (250 Hz) of a level hover, a GPS fix every ``gps_every``."""
    for _ in range(n):
        t_us += 4000
        if gps_every and (t_us // 4000) % gps_every == 0:
            hz.gps(t_us, 3, lat, lon, 0.0, 0.0)
        hz.imu(t_us, 0.0, 0.0, -9.80665, 0.0, 0.0, 0.3, 0.0, 0.0, False, False)
    return t_us


@pytest.mark.parametrize("fix,reason", [
    ({"lat_deg": math.nan}, "non_finite"),
    ({"lon_deg": math.inf}, "non_finite"),
    ({"fix_type": 0}, "no_fix"),
    ({"fix_type": 2}, "no_fix"),
    ({"lat_deg": 91.0}, "invalid"),
    ({"lon_deg": -181.0}, "invalid"),
    ({"lat_deg": 0.0, "lon_deg": 0.0}, "invalid"),
    ({"h_acc_m": 25.0}, "inaccurate"),
    ({"t_us": 0}, "out_of_order"),
])
def test_bad_fixes_are_counted_by_reason_and_never_fused(fix, reason):
    ekf = make_ekf("default")
    hz = ekf.horizontal
    t = hover(hz, 0, 10, gps_every=0)
    good = GpsSample(t_us=t, fix_type=3, lat_deg=HOME[0], lon_deg=HOME[1], alt_msl_m=489.4, ground_speed_m_s=0.0,
                     course_rad=0.0)
    feed_gps(ekf, good)
    t = hover(hz, t, 100, gps_every=0)
    x0 = hz.output()
    fused = hz.gps_fused
    bad = msgspec.structs.replace(good, **{"t_us": t, "lat_deg": HOME[0] + DLAT_5M, **fix})
    feed_gps(ekf, bad)
    assert hz.gps_rejected[reason] == 1 and sum(hz.gps_rejected.values()) == 1
    assert hz.gps_fused == fused
    assert hz.output() == x0


def test_a_fix_before_any_imu_or_heading_initialises_the_origin():
    ekf = make_ekf("default")
    hz = ekf.horizontal
    assert not hz.valid() and math.isnan(hz.output()[0]) and hz.coasting_s() == math.inf
    feed_gps(ekf, GpsSample(t_us=1000, fix_type=3, lat_deg=HOME[0], lon_deg=HOME[1], alt_msl_m=489.4,
                            ground_speed_m_s=1.0, course_rad=math.pi / 2))
    assert hz.origin == HOME and hz.initialised
    x, y, vx, vy = hz.output()[:4]
    assert (x, y) == (0.0, 0.0) and vx == pytest.approx(0.0, abs=1e-12) and vy == pytest.approx(1.0)
    assert not hz.valid()  # no IMU step yet


def test_unknown_course_fuses_the_position_not_the_velocity():
    hz = core()
    t = hover(hz, 0, 1, gps_every=1)
    t = hover(hz, t, 200)
    v_fused = hz.vel_fused
    assert hz.gps(t + 1000, 3, HOME[0], HOME[1], math.nan, math.nan) == ""
    assert hz.vel_fused == v_fused and hz.gps_fused > 1


def test_level_hover_converges_and_is_valid():
    hz = core()
    t = hover(hz, 0, 1, gps_every=1)
    t = hover(hz, t, 2500)
    x, y, vx, vy, ex, ey, wx, wy = hz.output()
    assert max(abs(x), abs(y), abs(vx), abs(vy), abs(ex), abs(ey)) < 1e-6
    assert hz.valid() and hz.pos_std_m() < 0.1 and hz.vel_std_m_s() < 0.1
    assert wx == pytest.approx(0.0, abs=1e-6) and wy == pytest.approx(0.0, abs=1e-6)


def test_a_non_finite_step_resets_and_the_next_fix_re_anchors():
    hz = core()
    t = hover(hz, 0, 1, gps_every=1)
    t = hover(hz, t, 100)
    for _ in range(10):  # its caller validates the IMU; a NaN attitude is still no crash
        t += 4000
        hz.imu(t, 0.0, 0.0, -9.8, math.nan, 0.0, 0.0, 0.0, 0.0, False, False)
    assert not hz.initialised and math.isnan(hz.output()[0]) and not hz.valid() and hz.diverged == 1
    assert hz.gps(t + 1000, 3, HOME[0], HOME[1], 0.0, 0.0) == ""
    assert hz.initialised and hz.gps_resets == 1


def test_a_px4_reboot_moves_the_clock_and_the_coast_runs_on():
    hz = core()
    t = hover(hz, 10_000_000, 1, gps_every=1)
    t = hover(hz, t, 250)
    c0 = hz.coasting_s()
    hz.imu(4000, 0.0, 0.0, -9.80665, 0.0, 0.0, 0.3, 0.0, 0.0, False, False)  # the new boot clock
    t = hover(hz, 4000, 250, gps_every=0)
    assert hz.coasting_s() == pytest.approx(c0 + 1.0, abs=0.01)
    assert hz.gps(t + 1000, 3, HOME[0], HOME[1], 0.0, 0.0) == ""  # in order on the new clock
    assert hz.coasting_s() == 0.0


def test_params_come_from_the_ekf_params():
    p = horizontal_params(default_params("default", drag_coeff_1_s=0.7, horiz_valid_pos_std_m=3.0,
                                         horiz_accel_fuse_samples=2))
    assert (p.drag_1_s, p.valid_pos_std_m, p.accel_fuse_samples) == (0.7, 3.0, 2)
    with pytest.raises(ValueError, match="horiz_accel_fuse_samples"):
        default_params("default", horiz_accel_fuse_samples=0)
    with pytest.raises(ValueError, match="horiz_gps_pos_meas_m"):
        default_params("default", horiz_gps_pos_meas_m=0.0)


# --- the published estimate ----------------------------------------------------------------------------


def test_estimator_state_carries_the_horizontal_channel():
    ekf, _rows = calm_replay()
    st = estimator_state(ekf, 123, "baro")
    assert isinstance(st, EstimatorState)
    x, y, vx, vy, ex, ey, wx, wy = ekf.horizontal.output()
    assert (st.x_ned_m, st.y_ned_m, st.vx_ned_m_s, st.vy_ned_m_s) == (x, y, vx, vy)
    assert (st.ext_accel_x_ned_m_s2, st.ext_accel_y_ned_m_s2, st.wind_x_ned_m_s, st.wind_y_ned_m_s) == (ex, ey, wx, wy)
    assert st.yaw_rad == ekf.heading_rad
    h = st.horizontal
    assert h.valid and h.gps_fused > 200 and h.pos_std_m < 0.2 and h.coasting_s < 0.2
    assert set(h.gps_rejected) >= {"jump", "no_fix", "non_finite", "invalid"}
    # the vehicle: the vertical channel's identification, the horizontal drag in use
    assert st.vehicle.drag_xy_1_s == ekf.horizontal.drag_xy_1_s
    assert st.vehicle.motor_tau_s == ekf.vert.identity().motor_tau_s
    assert st.roll_rad == ekf.state()[0] and st.z_ned_m == ekf.state()[3]  # the rest as before


def test_seed_model_and_a_disabled_channel_publish_nan():
    for ekf in (make_ekf("seed"), make_ekf("default", default_params("default", horizontal=False))):
        st = estimator_state(ekf, 1)
        assert ekf.horizontal is None
        assert math.isnan(st.x_ned_m) and math.isnan(st.vx_ned_m_s) and math.isnan(st.wind_x_ned_m_s)
        assert st.ext_accel_x_ned_m_s2 == 0.0 and not st.horizontal.valid
    assert math.isnan(estimator_state(make_ekf("seed"), 1).yaw_rad)
