"""The estimator's pure EKF core: equations, convergence, tilt tracking, resets, bad inputs.

``harness.estimator_reference`` holds dense references written from the equations (generic
numpy matrices, complex-step Jacobians, the literal Joseph product, joint multi-dimensional
updates, the vertical model choice written out from its documented rules), independent of the
sparse scalar kernels they check.

The default model is held on the take-off ground (z = 0, the altimeter's reading its offset) only
once PX4 says it is disarmed on the ground before any arming (:func:`on_the_ground`), until the
take-off; without any status there is no hold (z is the altimeter's reading, its origin taken as
the ground). Tests of airborne behaviour call :func:`airborne` first.
"""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from harness.estimator_reference import IA, IV, RefAux, ref_default_gps, ref_default_step, ref_seed_step
from services.estimator import models as M
from services.estimator.ekf import DefaultEkf, SeedEkf, make_ekf
from services.estimator.models import EkfParams, default_params

G = 9.80665


DT = 0.004


Z, VZ, BAZ, KT, BALT, BGPS = 3, 4, 5, 12, 13, 14  # default-model state indices


def random_spd(rng: np.random.Generator, n: int, scale: float) -> np.ndarray:
    a = rng.normal(size=(n, n)) * scale
    return a @ a.T + np.eye(n) * scale * scale


def seed_start(rng):
    x = np.array([0.1, -0.05, 0.2, -2.0, 0.5])
    P = np.zeros((5, 5))
    P[0, 0], P[1, 1], P[2, 2] = 0.01, 0.02, 0.03
    P[3:5, 3:5] = random_spd(rng, 2, 0.2)
    return x, P


def default_start(rng, z=-2.0, vz=0.5):
    x = np.array([0.12, -0.07, 0.2, z, vz, 0.03, 0.002, -0.003, -0.25, 0.35, 0.02, -0.01, 19.0, 0.4, -480.0])
    P = np.zeros((15, 15))
    P[np.ix_(IA, IA)] = random_spd(rng, 8, 0.05)
    P[2, 2] = 0.03
    P[np.ix_(IV, IV)] = random_spd(rng, 6, 0.1)
    return x, P


def per_axis_params(**kw):
    """Default-model parameters with clearly different x and y noise, so a swapped axis shows."""
    base = {"gyro_noise_rad_s_rt_hz": 0.004, "gyro_noise_y_rad_s_rt_hz": 0.0015, "accel_meas_m_s2": 0.3,
            "accel_meas_y_m_s2": 0.9}
    base.update(kw)
    return default_params("default", **base)


def airborne(e):
    """PX4 says: armed, in the air (the default model is not held on the ground, and never will be)."""
    e.vehicle_state(True, False)
    return e


def on_the_ground(e):
    """PX4 says: disarmed, on the ground, before any arming (the default model holds z = 0)."""
    e.vehicle_state(False, True)
    return e


IMU_SAMPLE = (0.3, -0.4, -9.7, 0.2, -0.1, 0.25, 0.004, 0.0041)  # ax ay az p q r accel_dt gyro_dt


def matrix(ekf):
    return np.array(ekf.covariance_matrix())


# the default model's discrete situations for one step: the statuses (armed, on_ground) PX4 told
# after the filter initialised (the first hold moves the height so far into the offsets), the
# accelerometer clip flag, and the resulting (ground_lock, at_rest)
SITUATIONS = {
    "no_status": ((), 0, (False, False)),
    "ground_locked": (((False, True),), 0, (True, True)),
    "ground_locked_armed": (((False, True), (True, True)), 0, (True, False)),  # b_alt: the flight random walk
    "airborne": (((True, False),), 0, (False, False)),
    "at_rest_after_flight": (((False, True), (True, False), (False, True)), 0, (False, True)),
    "airborne_clipped": (((True, False),), 4, (False, False)),
}


def feed_static(e, seconds, roll=0.0, pitch=0.0, t0_us=0, seed=1, z=-1.0, noise=1.0, gyro_bias=(0.0, 0.0)):
    """A vehicle at rest (on a slope of roll/pitch), level altimeter at z."""
    r = random.Random(seed)
    fx, fy, fz = G * math.sin(pitch), -G * math.cos(pitch) * math.sin(roll), -G * math.cos(pitch) * math.cos(roll)
    n = round(seconds / DT)
    last = None
    for k in range(n):
        t = t0_us + (k + 1) * 4000
        if k % 5 == 0:
            e.altimeter(t, z + r.gauss(0, 0.01 * noise))
        last = e.imu(t, fx + r.gauss(0, 0.05 * noise), fy + r.gauss(0, 0.05 * noise), fz + r.gauss(0, 0.05 * noise),
                     gyro_bias[0] + r.gauss(0, 0.004 * noise), gyro_bias[1] + r.gauss(0, 0.004 * noise),
                     r.gauss(0, 0.004 * noise), DT, DT)
    return t0_us + n * 4000, last


def fly_tilt_step(model, tilt_deg=10.0, seconds=8.0, seed=3, lost=0.0):
    """Hovering multirotor (1 kg, linear drag c, thrust along body -z holding altitude) rolls to
    tilt_deg at t=2 s and holds it: accelerates sideways until drag balances. Integrated at 1 kHz
    independently of the filter. ``lost``: the fraction of IMU samples lost on the way to the
    filter (each sample's dt is still 4 ms: the bridge got them all). Returns the worst |roll
    error| after the step (deg)."""
    e = make_ekf(model)
    lose = random.Random(seed + 1)
    c = e.params.drag_coeff_1_s
    r = random.Random(seed)
    vy = 0.0  # NED east velocity (roll right accelerates east)
    roll = 0.0
    worst = 0.0
    e.altimeter(1, -2.0)
    t_us = 0
    for k in range(round(seconds * 1000)):
        t = k * 1e-3
        target = math.radians(tilt_deg) if t >= 2.0 else 0.0
        rate = max(-2.0, min(2.0, 8.0 * (target - roll)))
        roll += rate * 1e-3
        thrust = G / math.cos(roll)  # per unit mass, holds altitude
        ay_ned = thrust * math.sin(roll) - c * vy  # body -z thrust rotated by roll, drag
        vy += ay_ned * 1e-3
        if k % 4 == 3:
            t_us = (k + 1) * 1000
            # specific force in body FRD: (thrust + drag) / m rotated into the body
            dy = -c * vy
            fy = math.cos(roll) * dy
            fz = -thrust - math.sin(roll) * dy
            if k % 20 == 19:
                e.altimeter(t_us, -2.0 + r.gauss(0, 0.01))
            if t > 1.0 and lose.random() < lost:
                continue
            e.imu(t_us, r.gauss(0, 0.05), fy + r.gauss(0, 0.05), fz + r.gauss(0, 0.05),
                  rate + r.gauss(0, 0.004), r.gauss(0, 0.004), r.gauss(0, 0.004), DT, DT)
            if t > 2.0:
                worst = max(worst, abs(math.degrees(e.state()[0] - roll)))
    return worst, math.degrees(e.state()[0]), math.degrees(roll)


def initialised(model, params=None):
    e = make_ekf(model, params)
    e.altimeter(1, -1.0)
    t, _ = feed_static(e, 1.0, noise=0.0)
    return e, t


def test_seed_single_step_by_hand():
    """One step of the roll channel and the vertical channel written out from the equations."""
    prm = default_params("seed")
    e = SeedEkf(prm)
    e.set_state([0.1, -0.05, 0.2, -2.0, 0.5], np.diag([0.01, 0.02, 0.03, 0.04, 0.05]).tolist(), t_us=1000)
    ax, ay, az, p, q, r, adt, gdt = IMU_SAMPLE
    flags = e.imu(5000, ax, ay, az, p, q, r, adt, gdt)
    assert flags == M.OK
    x = e.state()
    P = matrix(e)
    # roll: integrate, P- = P + Q, a_y = -g sin(phi), H = -g cos(phi), K = P H / (H P H + R), update
    phi_m = 0.1 + 0.2 * 0.0041
    p_m = 0.01 + prm.gyro_noise_rad_s_rt_hz ** 2 * 0.0041
    h = -G * math.cos(phi_m)
    k = p_m * h / (h * p_m * h + prm.accel_meas_m_s2 ** 2)
    assert x[0] == pytest.approx(phi_m + k * (ay - (-G * math.sin(phi_m))), abs=1e-15)
    assert P[0, 0] == pytest.approx((1 - k * h) * p_m, rel=1e-13)
    # vertical: (4) z + vz dt, vz + (az + g) dt, F P F^T + Q; no altimeter this step
    assert x[3] == pytest.approx(-2.0 + 0.5 * 0.004, abs=1e-15)
    assert x[4] == pytest.approx(0.5 + (-9.7 + G) * 0.004, abs=1e-15)
    assert P[3, 3] == pytest.approx(0.04 + 0.004 ** 2 * 0.05 + prm.z_noise_m_rt_hz ** 2 * 0.004, rel=1e-13)
    assert P[3, 4] == pytest.approx(0.004 * 0.05, rel=1e-13)
    # yaw rate: random walk, then H = [0 0 1 0 0]
    pr = 0.03 + prm.yaw_rate_rw_rad_s2_rt_hz ** 2 * 0.0041
    kr = pr / (pr + prm.gyro_z_meas_rad_s ** 2)
    assert x[2] == pytest.approx(0.2 + kr * (0.25 - 0.2), abs=1e-15)
    assert P[2, 2] == pytest.approx((1 - kr) * pr, rel=1e-12)


@pytest.mark.parametrize("with_alt", [False, True])
def test_seed_step_matches_dense_equations(with_alt):
    rng = np.random.default_rng(3)
    prm = default_params("seed")
    x, P = seed_start(rng)
    e = SeedEkf(prm)
    e.set_state(x.tolist(), P.tolist(), t_us=1000)
    if with_alt:
        e.altimeter(4000, -1.9)
    e.imu(5000, *IMU_SAMPLE)
    xr, Pr = ref_seed_step(x, P, IMU_SAMPLE, prm, alt=-1.9 if with_alt else None)
    np.testing.assert_allclose(e.state(), xr, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(matrix(e), Pr, rtol=1e-10, atol=1e-15)


@pytest.mark.parametrize("with_alt", [False, True])
@pytest.mark.parametrize("situation", list(SITUATIONS))
def test_default_step_matches_dense_equations(situation, with_alt):
    rng = np.random.default_rng(4)
    prm = per_axis_params()
    told, clip, (lock, rest) = SITUATIONS[situation]
    # on the ground vz starts near 0 (the pseudo-measurements pin it; the altimeter agrees); a
    # height of 3 cm before the hold: moved into the offsets
    flying = situation.startswith("airborne") or situation == "no_status"
    x, P = default_start(rng, *((-2.0, 0.5) if flying else (0.03, 0.02)))
    e = DefaultEkf(prm)
    e.set_state(x.tolist(), P.tolist(), t_us=1000)
    ref = RefAux()
    for armed, on_ground in told:
        e.vehicle_state(armed, on_ground)
        ref.vehicle_state(armed, on_ground, x)
    assert (ref.ground_lock, ref.at_rest) == (lock, rest)
    if lock:
        assert x[Z] == 0.0 and x[BALT] == pytest.approx(0.43) and x[BGPS] == pytest.approx(-479.97)
        np.testing.assert_array_equal(e.state(), x)
    alt = x[Z] + x[BALT] + 0.03 if with_alt else None
    if with_alt:
        e.altimeter(3000, alt)  # 2 ms older than the IMU sample: latency-compensated
    flags = e.imu(5000, *IMU_SAMPLE, accel_clip=clip)
    assert not flags & (M.ACCEL_GATED | M.YAW_GATED | M.ALT_GATED)
    assert bool(flags & M.ACCEL_SKIPPED) == bool(clip)
    assert (e.vert.ground_lock, e.vert.at_rest) == (lock, rest)
    xr, Pr = ref_default_step(x, P, IMU_SAMPLE, prm, alt=alt, alt_lat_s=0.002, t_us=5000, aux=ref,
                              clipped=bool(clip))
    assert e.vert.mode == ref.mode == "accel"
    np.testing.assert_allclose(e.state(), xr, rtol=1e-11, atol=1e-14)
    np.testing.assert_allclose(matrix(e), Pr, rtol=1e-9, atol=1e-14)


def test_default_many_steps_match_dense_equations():
    """400 steps through every situation of the vertical channel: disarmed on the ground (at rest,
    ground-locked from the first status, the 3 cm of height seen before it moved into the offsets),
    armed at idle thrust (locked, the flight random walk of b_alt), the command above
    thrust_min_model (the lock ends on that very step, PX4 still saying on the ground), accel mode,
    the thrust model once its residual settled (tilted, so cos(roll) cos(pitch) matters), the
    command going stale (accel mode again); with the altimeter every 5th sample and GPS altitude
    and velocity every 25th. The model choice, the lagged thrust, the state and the
    covariance must equal the dense reference's at every step."""
    rng = np.random.default_rng(5)
    # the reference has no gates: the accelerometer and yaw gates off, the data inside the
    # altimeter's and GPS's (innovations of a few cm against sigmas of 6.5 cm and 0.5 m)
    prm = per_axis_params(gate_chi2_1dof=1e12)
    x, P = default_start(rng, z=0.03, vz=0.0)
    x[0], x[1] = 0.35, -0.2
    e = DefaultEkf(prm)
    e.set_state(x.tolist(), P.tolist(), t_us=0)
    vp = e.vparams
    ref = RefAux()
    r = random.Random(5)
    modes = []
    released = None  # (step, lagged thrust before, after) when the lock ended
    for k in range(1, 401):
        t = k * 4000
        if k <= 40:
            armed, on_ground, cmd = False, True, None
        elif k <= 80:
            armed, on_ground, cmd = True, True, 0.1
        elif k <= 300:
            armed, on_ground, cmd = True, k < 200, 0.5
        else:
            armed, on_ground, cmd = True, False, None
        e.vehicle_state(armed, on_ground)
        ref.vehicle_state(armed, on_ground, x)
        if k == 1:
            assert e.vert.ground_lock and x[Z] == 0.0 and e.state()[Z] == 0.0
        if cmd is not None:
            e.thrust(t - 2000, cmd)
            ref.add_thrust(t - 2000, cmd)
        # specific force z: what the thrust model says once the motors spin up (so its residual
        # settles), the ground's -g before
        az = -x[KT] * ref.lag * math.cos(x[0]) * math.cos(x[1]) if ref.lag > 0.3 else -G
        imu = (r.gauss(0.2, 0.3), r.gauss(-0.3, 0.3), az + r.gauss(0, 0.3), r.gauss(0, 0.2), r.gauss(0, 0.2),
               r.gauss(0.1, 0.05), 0.004, 0.004)
        alt = x[Z] + x[BALT] + r.gauss(0, 0.02) if k % 5 == 0 else None
        if alt is not None:
            e.altimeter(t - 2000, alt)
        lag0, locked = e.vert.thrust_lag, e.vert.ground_lock
        e.imu(t, *imu)
        if locked and not e.vert.ground_lock:
            released = (k, lag0, e.vert.thrust_lag)
        x, P = ref_default_step(x, P, imu, prm, alt=alt, alt_lat_s=0.002, t_us=t, aux=ref)
        assert (e.vert.mode, e.vert.ground_lock, e.vert.at_rest) == (ref.mode, ref.ground_lock, ref.at_rest), k
        assert e.vert.thrust_lag == pytest.approx(ref.lag, abs=1e-15)
        modes.append(ref.mode)
        if k % 25 == 0:
            # PX4's heading: taken on the ground, ignored in flight (integrated from the body rates)
            psi = 0.3 + 0.01 * k
            e.heading(psi)
            ref.heading(psi)
            assert e.heading_rad == pytest.approx(ref.heading_rad, abs=1e-12)
            gps_alt, vn, ve = -(x[Z] + x[BGPS]) + r.gauss(0, 0.3), r.gauss(0.1, 0.1), r.gauss(-0.2, 0.1)
            assert e.gps(t + 100, gps_alt, vn, ve) & M.ALT_FUSED
            x, P = ref_default_gps(x, P, prm, gps_alt, vn, ve, ref.heading_rad)
        if k % 50 == 0 or k == 400:
            np.testing.assert_allclose(e.state(), x, rtol=1e-9, atol=1e-12, err_msg=f"step {k}")
            np.testing.assert_allclose(matrix(e), P, rtol=1e-9, atol=1e-13, err_msg=f"step {k}")
    # every situation was visited; the lock ended in an IMU step, on the ground, as the lagged
    # thrust crossed thrust_min_model
    assert released is not None and 80 < released[0] < 200
    assert released[1] < vp.thrust_min_model <= released[2]
    assert modes[:100].count("thrust") == 0 and modes.count("thrust") > 50 and modes[-1] == "accel"
    assert e.gps_vel_updates == 16 and e.vert.gps_updates == 16
    assert e.heading_rad != 0.3 + 0.01 * 400  # in flight PX4's heading was not taken
    assert np.all(np.linalg.eigvalsh(matrix(e)) > 0)


def test_covariance_is_symmetric_and_blocks_uncoupled():
    e = make_ekf("default")
    feed_static(e, 2.0)
    airborne(e)
    e.heading(0.5)
    t, _ = feed_static(e, 1.0, t0_us=e.t_us)
    e.gps(t + 1, 480.0, 0.0, 0.0)
    P = matrix(e)
    np.testing.assert_array_equal(P, P.T)
    assert len(e.state()) == len(M.DEFAULT_STATES) == len(e.state_names) == 15
    assert P.shape == (15, 15)
    # attitude (8), yaw rate, vertical (6): every entry between two blocks exactly 0
    blocks = [set(IA), {2}, set(IV)]
    assert set().union(*blocks) == set(range(15))
    for i in range(15):
        for j in range(15):
            if not any(i in b and j in b for b in blocks):
                assert P[i, j] == 0.0, (i, j)
    for b in blocks:
        idx = sorted(b)
        assert np.all(np.linalg.eigvalsh(P[np.ix_(idx, idx)]) > 0)


@pytest.mark.parametrize("model", M.MODELS)
def test_initialised_from_first_samples_only(model):
    e = on_the_ground(make_ekf(model))
    for k in range(40):  # no altimeter yet: never runs
        f = e.imu((k + 1) * 4000, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT)
        assert f & M.NOT_INITIALISED
    assert not e.initialised and e.imu_steps == 0
    assert e.health()["reason"].startswith("initialising")
    e.altimeter(200_000, -3.0)
    f = e.imu(204_000, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT)
    assert f & M.INITIALISED_NOW and e.initialised
    x = e.state()
    if model == "seed":
        assert x[Z] == -3.0 and x[VZ] == 0.0
    else:  # on the take-off ground: height 0, the altimeter's first reading is its offset
        assert x[Z] == 0.0 and x[VZ] == 0.0 and x[BALT] == -3.0
        assert e.vert.ground_lock and e.vert.at_rest
    assert abs(x[0]) < 1e-12 and abs(x[1]) < 1e-12


def test_default_without_any_status_is_not_held_and_takes_the_altimeter_as_height():
    """No VehicleStatus at all (PX4's status not published): nothing says the vehicle is on the
    ground, so it is neither held nor at rest; the altimeter's origin is taken as the ground."""
    e = make_ekf("default")
    e.altimeter(1, -3.0)
    _, flags = feed_static(e, e.params.init_samples * DT, noise=0.0, z=-3.0)
    assert flags & M.INITIALISED_NOW
    x = e.state()
    assert x[Z] == -3.0 and x[BALT] == 0.0
    assert not e.vert.ground_lock and not e.vert.at_rest
    feed_static(e, 2.0, t0_us=e.t_us, z=-3.0)
    assert e.state()[Z] == pytest.approx(-3.0, abs=0.02) and not e.vert.ground_lock
    e.heading(0.3)
    e.heading(0.4)
    assert e.heading_rad == 0.3  # not held: only the first heading is PX4's


def test_default_status_after_initialisation_moves_the_height_into_the_offsets():
    """The filter initialised before PX4's first status (it took the altimeter's -3 m, and the GPS,
    as height); then PX4 says disarmed on the ground: the height so far is the altimeter's and the
    GPS' offset, z = 0, with no jump in the predicted altimeter or GPS altitude, so the next samples
    are not gated and z stays at 0."""
    e = make_ekf("default")
    e.altimeter(1, -3.0)
    t, _ = feed_static(e, 1.0, z=-3.0)
    e.gps(t + 1, 480.0, math.nan, math.nan)
    t, _ = feed_static(e, 1.0, t0_us=t, z=-3.0, seed=2)
    assert not e.vert.ground_lock
    x0 = e.state()
    assert x0[Z] == pytest.approx(-3.0, abs=0.02)
    on_the_ground(e)
    x = e.state()
    assert e.vert.ground_lock and e.vert.at_rest
    assert x[Z] == 0.0
    assert x[BALT] == x0[BALT] + x0[Z] and x[BGPS] == x0[BGPS] + x0[Z]
    assert x[Z] + x[BALT] == pytest.approx(x0[Z] + x0[BALT], abs=1e-12)  # the predicted altimeter
    assert x[Z] + x[BGPS] == pytest.approx(x0[Z] + x0[BGPS], abs=1e-12)  # the predicted GPS altitude
    assert x[:Z] == x0[:Z] and x[VZ:BALT] == x0[VZ:BALT]  # nothing else moved
    gated = e.alt_gated
    inn = []
    for k in range(250):
        t += 4000
        if k % 5 == 0:
            e.altimeter(t, -3.0 + 0.01 * math.sin(k))
        if e.imu(t, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT) & M.ALT_FUSED:
            inn.append(e.inn_alt)
    assert e.alt_gated == gated and max(abs(v) for v in inn) < 0.05
    assert abs(e.state()[Z]) < 0.01 and e.state()[BALT] == pytest.approx(-3.0, abs=0.02)
    assert e.gps(t + 1, 480.0, math.nan, math.nan) & M.ALT_FUSED and abs(e.vert.inn_gps) < 0.1
    # a second "disarmed on the ground" changes nothing
    x1 = e.state()
    on_the_ground(e)
    assert e.state() == x1


def test_default_initialised_in_flight_takes_the_altimeter_as_height():
    """PX4 says it flies before the filter initialises (an estimator restart in the air): the
    altimeter's origin is taken as the ground, no offset."""
    e = airborne(make_ekf("default"))
    e.altimeter(1, -3.0)
    _, flags = feed_static(e, e.params.init_samples * DT, noise=0.0, z=-3.0)
    assert flags & M.INITIALISED_NOW
    x = e.state()
    assert x[Z] == -3.0 and x[BALT] == 0.0 and not e.vert.ground_lock


@pytest.mark.parametrize("model", M.MODELS)
def test_initial_attitude_from_gravity(model):
    e = make_ekf(model)
    e.altimeter(1, -1.0)
    roll, pitch = math.radians(7.0), math.radians(-4.0)
    _, flags = feed_static(e, e.params.init_samples * DT, roll=roll, pitch=pitch, noise=0.0)
    assert flags & M.INITIALISED_NOW
    assert e.state()[0] == pytest.approx(roll, abs=1e-3)
    assert e.state()[1] == pytest.approx(pitch, abs=1e-3)


@pytest.mark.parametrize("model", M.MODELS)
def test_static_imu_converges_to_level_and_holds(model):
    e = on_the_ground(make_ekf(model))
    e.altimeter(1, -1.0)
    feed_static(e, 0.2)
    # knock the estimate off level, with an honest covariance, then watch it come back
    x = e.state()
    x[0], x[1] = math.radians(5.0), math.radians(-4.0)
    P = matrix(e)
    P[0, 0] = P[1, 1] = math.radians(6.0) ** 2
    e.set_state(x, P.tolist(), t_us=e.t_us)
    t, _ = feed_static(e, 30.0, t0_us=e.t_us, seed=2)
    assert abs(math.degrees(e.state()[0])) < 0.3
    assert abs(math.degrees(e.state()[1])) < 0.3
    worst = 0.0
    for k in range(20):  # holds for 5 more minutes
        t, _ = feed_static(e, 15.0, t0_us=t, seed=10 + k)
        worst = max(worst, abs(e.state()[0]), abs(e.state()[1]))
    assert math.degrees(worst) < 0.3
    x = e.state()
    if model == "seed":
        assert abs(x[Z] + 1.0) < 0.02
    else:  # never flown: on the take-off ground, the altimeter's -1 m is its offset
        assert abs(x[Z]) < 0.02 and abs(x[BALT] + 1.0) < 0.02
    assert abs(x[VZ]) < 0.02
    assert e.health()["healthy"]


def test_default_learns_gyro_bias_at_rest():
    e = make_ekf("default")
    e.altimeter(1, -1.0)
    feed_static(e, 120.0, gyro_bias=(0.003, -0.002))
    x = e.state()
    assert x[6] == pytest.approx(0.003, abs=5e-4)
    assert x[7] == pytest.approx(-0.002, abs=5e-4)
    assert abs(math.degrees(x[0])) < 0.3 and abs(math.degrees(x[1])) < 0.3


@pytest.mark.parametrize("model", M.MODELS)
def test_static_tilt_step_is_tracked(model):
    """Level, then rotated by +10 deg roll (0.5 s at 20 deg/s) and left at rest (a slope).

    The seed's hover model is exact here and follows at once. For ``default`` a vehicle at rest
    on a slope is not flight (its drag model reads the tilted gravity as a sideways velocity
    building up), so it overshoots during the rotation and must settle on the slope."""
    e = make_ekf(model)
    e.altimeter(1, -1.0)
    t, _ = feed_static(e, 5.0)
    r = random.Random(7)
    rate = math.radians(20.0)
    roll = 0.0
    for _k in range(125):
        roll += rate * DT
        t += 4000
        e.imu(t, r.gauss(0, 0.05), -G * math.sin(roll) + r.gauss(0, 0.05), -G * math.cos(roll) + r.gauss(0, 0.05),
              rate + r.gauss(0, 0.004), r.gauss(0, 0.004), r.gauss(0, 0.004), DT, DT)
    if model == "seed":
        assert math.degrees(e.state()[0]) == pytest.approx(10.0, abs=0.3)  # followed the step
    feed_static(e, 10.0, roll=roll, t0_us=t, seed=8)
    assert math.degrees(e.state()[0]) == pytest.approx(10.0, abs=0.3)
    assert abs(math.degrees(e.state()[1])) < 0.3


def test_default_tracks_a_tilt_step_in_flight():
    worst, est, true = fly_tilt_step("default")
    assert true == pytest.approx(10.0, abs=0.01)
    assert est == pytest.approx(true, abs=0.3)
    assert worst < 0.5


@pytest.mark.parametrize("lost", [0.2, 0.5])
def test_default_tracks_a_tilt_step_through_lost_imu_samples(lost):
    """A lossy link between bridge and estimator: a sample's dt (4 ms, the bridge's) no longer
    spans the time since the filter's previous sample; the rotation over the lost samples is
    integrated at the rates of the sample after them, not dropped (what parted our attitude from
    PX4's by 15 deg at 2 % loss on a 125 Hz companion link)."""
    worst, est, true = fly_tilt_step("default", lost=lost)  # before: worst 1.6 / 3.8 deg
    assert est == pytest.approx(true, abs=0.3)
    assert worst < 0.5


def test_seed_hover_model_lags_a_tilt_step_in_flight():
    """The seed's known weakness (why ``default`` models the drag): f_y ~ 0 at the start of the
    manoeuvre reads as 'level', so it is pulled off by degrees."""
    worst_seed, _, _ = fly_tilt_step("seed")
    worst_default, _, _ = fly_tilt_step("default")
    assert worst_seed > 3 * worst_default
    assert worst_seed > 1.0


@pytest.mark.parametrize("model", M.MODELS)
def test_each_altimeter_sample_is_consumed_once(model):
    e = make_ekf(model)
    e.altimeter(1, -1.0)
    t, _ = feed_static(e, 1.0, noise=0.0)
    n0 = e.alt_updates
    e.altimeter(t + 1, -1.0)
    f1 = e.imu(t + 4000, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT)
    f2 = e.imu(t + 8000, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT)
    assert f1 & M.ALT_FUSED and not f2 & M.ALT_FUSED
    assert e.alt_updates == n0 + 1
    # a newer sample replaces an unconsumed one (counted); a stale or repeated one is rejected
    ow = e.rejected_alt["overwritten"]
    e.altimeter(t + 9000, -1.0)
    e.altimeter(t + 10000, -1.0)
    assert e.rejected_alt["overwritten"] == ow + 1
    assert e.altimeter(t + 10000, -1.0) == M.REJECT_ORDER
    assert e.altimeter(t + 5000, -1.0) == M.REJECT_ORDER
    assert e.rejected_alt["out_of_order"] == 2
    e.imu(t + 12000, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT)
    assert e.alt_updates == n0 + 2


@pytest.mark.parametrize("flying", [True, False])
def test_default_altimeter_reset_causes_no_jump(flying):
    e = airborne(make_ekf("default")) if flying else on_the_ground(make_ekf("default"))
    e.altimeter(1, -2.0)
    t, _ = feed_static(e, 5.0, z=-2.0)
    z_before = e.state()[Z]
    assert z_before == pytest.approx(-2.0 if flying else 0.0, abs=0.02)
    r = random.Random(9)
    zs = []
    for k in range(500):  # PX4 re-references its z by +1.5 m: counter 0 -> 1
        t += 4000
        if k % 5 == 0:
            e.altimeter(t, -2.0 + 1.5 + r.gauss(0, 0.01), 1)
        f = e.imu(t, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT)
        assert not f & M.ALT_GATED
        zs.append(e.state()[Z])
    assert e.alt_resets == 1
    assert max(abs(z - z_before) for z in zs) < 0.02
    assert e.state()[BALT] == pytest.approx(-0.5 - z_before, abs=0.02)  # the offset took the new origin
    if not flying:
        return
    # and the new reference is tracked: climb 1 m in the new frame, the estimate follows 1 m
    for k in range(1000):
        t += 4000
        if k % 5 == 0:
            e.altimeter(t, -0.5 - min(1.0, k / 500) + r.gauss(0, 0.01), 1)
        e.imu(t, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT)
    assert e.state()[Z] == pytest.approx(z_before - 1.0, abs=0.05)


def test_default_altimeter_reset_whose_step_lands_one_sample_late_causes_no_jump():
    """PX4 averages baro samples over its publication interval: the first sample with the new
    calibration_count may still carry mostly the old offset and the step arrive a sample later
    (seen on PX4 SIH over uORB: count 0 -> 1, then -0.7 m). Both are re-referenced, not fused."""
    e = airborne(make_ekf("default"))
    e.altimeter(1, -2.0)
    t, _ = feed_static(e, 5.0, z=-2.0)
    z_before = e.state()[Z]
    r = random.Random(4)
    zs = []
    for k in range(750):
        t += 4000
        if k % 25 == 0:  # 10 Hz, as vehicle_air_data
            n = k // 25
            z_alt = -2.0 if n == 0 else -2.0 - 0.1 if n == 1 else -2.0 - 0.7  # a mixed sample, then the step
            e.altimeter(t, z_alt + r.gauss(0, 0.01), 0 if n == 0 else 1)
        e.imu(t, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT)
        zs.append(e.state()[Z])
    assert e.alt_resets == 1
    assert max(abs(z - z_before) for z in zs) < 0.02


def test_seed_ignores_resets_and_jumps():
    e = make_ekf("seed")
    e.altimeter(1, -2.0)
    t, _ = feed_static(e, 5.0, z=-2.0)
    for k in range(500):
        t += 4000
        if k % 5 == 0:
            e.altimeter(t, -0.5, 1)
        e.imu(t, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT)
    assert e.alt_resets == 1  # counted
    assert e.state()[3] > -1.0  # but followed: the 1.5 m step is in the estimate


def test_default_gates_an_altimeter_spike_and_recovers_from_a_persistent_step():
    """In accel mode (no thrust model) a persistent disagreement is taken as the vehicle's height
    having drifted: after alt_jump_s gated, z and vz are reopened and the altimeter fused again
    (counted as an altimeter jump, flagged FORCED); the offset does not take the step."""
    e = airborne(make_ekf("default"))
    e.altimeter(1, -2.0)
    t, _ = feed_static(e, 5.0, z=-2.0)
    z0 = e.state()[Z]
    b0 = e.state()[BALT]
    e.altimeter(t + 1, 3.0)  # spike
    f = e.imu(t + 4000, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT)
    assert f & M.ALT_GATED and e.alt_gated == 1
    assert e.state()[Z] == pytest.approx(z0, abs=1e-3)
    # a persistent 1 m step without a reset: gated at first, then forced back in (counted)
    t += 4000
    forced = 0
    for k in range(1500):
        t += 4000
        if k % 5 == 0:
            e.altimeter(t, -3.0)
        f = e.imu(t, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT)
        forced += bool(f & M.FORCED)
    assert e.vert.mode == "accel"
    assert e.health()["alt_jumps"] == forced >= 1
    assert e.forced["alt"] == forced and e.health()["gated"]["alt_forced"] == forced
    assert e.state()[Z] == pytest.approx(-3.0, abs=0.05)
    assert e.state()[BALT] == pytest.approx(b0, abs=0.05)


def test_altimeter_latency_is_compensated():
    prm = default_params("default")
    for comp, expect in ((True, True), (False, False)):
        e = airborne(DefaultEkf(prm.replace(alt_latency_comp=comp)))
        x = [0.0] * 15
        x[Z], x[VZ], x[KT] = -2.0, -1.0, 19.6
        e.set_state(x, np.diag([1e-4] * 3 + [0.01, 1e-4] + [1e-4] * 10).tolist(), t_us=100_000)
        # climbing at 1 m/s; the altimeter saw z = -2.0 + 1.0 * 0.05 s ago... i.e. the same truth
        e.altimeter(100_000 - 50_000 + 4000, -2.0 + 1.0 * 0.05)
        e.imu(104_000, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT)
        assert (abs(e.inn_alt) < 0.005) == expect


@pytest.mark.parametrize("model", M.MODELS)
@pytest.mark.parametrize(("field", "value", "flag", "counter"), [
    (1, float("nan"), M.REJECT_NON_FINITE, "non_finite"),
    (3, float("inf"), M.REJECT_NON_FINITE, "non_finite"),
    (5, float("-inf"), M.REJECT_NON_FINITE, "non_finite"),
    (8, float("nan"), M.REJECT_NON_FINITE, "non_finite"),
    (2, 5000.0, M.REJECT_RANGE, "out_of_range"),
    (6, 500.0, M.REJECT_RANGE, "out_of_range"),
    (7, 0.0, M.DT_INVALID, "dt_invalid"),
    (8, -0.004, M.DT_INVALID, "dt_invalid"),
    (7, 0.06, M.DT_INVALID, "dt_invalid"),
])
def test_bad_imu_samples_are_rejected_and_counted(model, field, value, flag, counter):
    e, t = initialised(model)
    x0, P0, steps0 = e.state(), e.covariance(), e.imu_steps
    sample = [t + 4000, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT]
    sample[field] = value
    assert e.imu(*sample) == flag
    assert e.rejected_imu[counter] == 1
    assert e.state() == x0 and e.covariance() == P0 and e.imu_steps == steps0  # not propagated
    assert e.health()["rejected_imu"][counter] == 1
    assert e.imu(t + 8000, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT) == M.OK  # good data still flows


@pytest.mark.parametrize("model", M.MODELS)
def test_out_of_order_and_duplicate_imu_rejected(model):
    e, t = initialised(model)
    x0 = e.state()
    assert e.imu(t, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT) == M.REJECT_ORDER  # duplicate
    assert e.imu(t - 4000, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT) == M.REJECT_ORDER  # stale
    assert e.rejected_imu["out_of_order"] == 2 and e.state() == x0


@pytest.mark.parametrize("model", M.MODELS)
def test_missing_imu_samples_flagged_as_gap(model):
    e, t = initialised(model)
    ref, _ = initialised(model)
    f = e.imu(t + 200_000, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT)  # 0.2 s of IMU missing
    assert f & M.GAP and e.imu_gaps == 1 and e.health()["imu_gaps"] == 1
    assert ref.imu(t + 4000, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT) == M.OK
    assert e.imu_steps == ref.imu_steps
    if model == "default":  # the lost time is in the covariance: attitude block, yaw rate, z, vz (the
        # vertical random walks over a gap: test_estimator_vertical.py)
        grown = [0, 1, 2, Z, VZ, 6, 7, 8, 9, 10, 11]
        assert all(matrix(e)[i, i] > matrix(ref)[i, i] for i in grown), \
            [(i, matrix(e)[i, i], matrix(ref)[i, i]) for i in grown]


@pytest.mark.parametrize("model", M.MODELS)
def test_bad_altimeter_samples_rejected(model):
    e, t = initialised(model)
    assert e.altimeter(t + 1, float("nan")) == M.REJECT_NON_FINITE
    assert e.altimeter(t + 2, float("inf")) == M.REJECT_NON_FINITE
    assert e.altimeter(t + 3, 1e9) == M.REJECT_RANGE
    assert e.rejected_alt["non_finite"] == 2 and e.rejected_alt["out_of_range"] == 1
    n = e.alt_updates
    e.imu(t + 4000, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT)
    assert e.alt_updates == n


@pytest.mark.parametrize("model", M.MODELS)
def test_missing_altimeter_makes_unhealthy(model):
    e, t = initialised(model)
    assert e.health()["healthy"]
    timeout = e.params.alt_timeout_s
    n = round((timeout + 0.3) / DT)  # IMU for 0.3 s beyond the timeout, no altimeter
    for k in range(n):
        e.imu(t + (k + 1) * 4000, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT)
        if k == round(timeout / DT) - 10:
            assert e.health()["healthy"]  # a hole shorter than the timeout is ridden through
    h = e.health()
    assert not h["healthy"] and "altimeter" in h["reason"]
    assert timeout + 0.3 <= h["time_since_alt_s"] < timeout + 0.33


def test_default_skips_accel_update_when_far_from_g_or_clipping():
    e, t = initialised("default")
    f = e.imu(t + 4000, 0.0, 0.0, -G - 8.0, 0.0, 0.0, 0.0, DT, DT)  # hard vertical kick
    assert f & M.ACCEL_SKIPPED
    f = e.imu(t + 8000, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT, accel_clip=4)
    assert f & M.ACCEL_SKIPPED
    assert e.accel_skipped == 2
    assert e.health()["accel_skipped"] == 2
    n = e.accel_updates()
    e.imu(t + 12000, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT)
    assert e.accel_updates() == n + 1


def test_default_deweights_accel_as_specific_force_leaves_g():
    e, t = initialised("default")
    p_before = matrix(e)[0, 0]
    e1, _ = initialised("default")
    e.imu(t + 4000, 0.0, 0.0, -G - 3.0, 0.0, 0.0, 0.0, DT, DT)  # |f| - g = 3: R x 3.25
    e1.imu(t + 4000, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT)
    assert matrix(e)[8, 8] > matrix(e1)[8, 8]  # body velocity learned less from this sample
    assert p_before > 0


def test_default_gates_accel_spike():
    # both axes at 0.1 m/s^2 noise: a 4 m/s^2 sideways innovation fails both gates
    e, t = initialised("default", default_params("default", accel_meas_m_s2=0.1, accel_meas_y_m_s2=0.1))
    x0 = e.state()
    f = e.imu(t + 4000, 4.0, -4.0, -G, 0.0, 0.0, 0.0, DT, DT)  # |f| ok, but 4 m/s^2 sideways
    assert f & M.ACCEL_GATED
    assert e.accel_gated == 2  # both axes
    assert abs(e.state()[0] - x0[0]) < 1e-4
    # per-axis noise: with the y axis at 2 m/s^2, the same sample fails the x gate only
    e, t = initialised("default", default_params("default", accel_meas_m_s2=0.1, accel_meas_y_m_s2=2.0))
    f = e.imu(t + 4000, 4.0, -4.0, -G, 0.0, 0.0, 0.0, DT, DT)
    assert f & M.ACCEL_GATED and e.accel_gated == 1
    assert math.isfinite(e.innovations()["accel_y"]) and e.nis()["accel"] != e.nis()["accel"]  # NaN: one gated


def test_gyro_clipping_skips_yaw_update():
    e, t = initialised("default")
    f = e.imu(t + 4000, 0.0, 0.0, -G, 0.0, 0.0, 30.0, DT, DT, gyro_clip=4)
    assert f & M.GYRO_CLIPPED and e.gyro_clipped == 1


def test_divergence_reinitialises_instead_of_publishing_nan():
    e, t = initialised("default")
    x = e.state()
    x[1] = math.pi / 2  # tan(pitch) blows up
    e.set_state(x, e.covariance(), t_us=t)
    f = e.imu(t + 4000, 0.0, 0.0, -G, 1.0, 1.0, 1.0, DT, DT)
    if f & M.DIVERGED:
        assert not e.initialised and e.diverged == 1
    assert all(math.isfinite(v) for v in e.state())


def test_params_validated():
    with pytest.raises(ValueError, match="accel_meas_m_s2"):
        EkfParams(accel_meas_m_s2=0.0)
    with pytest.raises(ValueError, match="finite"):
        EkfParams(gravity_m_s2=float("nan"))
    with pytest.raises(ValueError, match="unknown estimator model"):
        make_ekf("kalman9000")
    with pytest.raises(ValueError, match="couples"):
        P = np.eye(5)
        P[0, 3] = P[3, 0] = 0.1
        SeedEkf().set_state([0.0] * 5, P.tolist())
