"""The default model's horizontal channel: north/east position and velocity from GPS, the IMU and
the thrust/drag model (pure: no I/O, no clock; time is the ``t_us`` of the samples).

It runs beside the attitude EKF (``ekf.DefaultEkf`` calls :meth:`HorizontalFilter.imu` at the end
of every IMU step with its roll, pitch, heading, accelerometer z bias and vertical speed) and takes
the GPS fixes (:meth:`HorizontalFilter.gps`, from ``convert.feed_gps``). Frames: NED about the
origin, the first GPS fix fused; body FRD; units in the names.

State, per axis (north, east; the two axes are separate 4-state filters)::

    p  position (m)
    v  ground velocity (m/s)
    e  external acceleration (m/s^2): the horizontal force per unit mass that the thrust's tilt
       does not make; for a multirotor the drag on its air-relative velocity, e = -c (v - wind)
    d  attitude offset (m/s^2): the horizontal acceleration the EKF's roll/pitch error makes of the
       thrust (and a constant accelerometer x/y bias), a slow random walk

Process model (on every IMU sample)::

    p' = v,   v' = a_T + e + d,   e' = -c (a_T + e + d) + w_e,   d' = w_d

- ``a_T`` is the thrust's specific force tilted into NED: the thrust acts along body -z, so
  ``a_T = (R (0, 0, f_T))_NE`` with R from the EKF's roll, pitch and heading and ``f_T`` the
  bias-corrected accelerometer z minus the drag's body-z part (``(R^T D)_z``, from ``e`` and the
  vertical drag ``-c vz``). Not low-passed: the accelerometer z noise enters ``a_T`` only times the
  sine of the tilt (0.07 m/s^2 per sample in a hover, white: 2 mm/s of velocity), and a filter
  would only delay the thrust (measured: a 30 ms low-pass changed nothing on the sim's flights).
- ``e' = -c v'``: linear drag on the air-relative velocity with a wind that changes slowly (its
  random walk ``w_e = c w_wind``). This is what bounds the drift without GPS: the accelerometer
  keeps measuring ``e``, i.e. the air-relative velocity ``-e / c``, so only the wind's change
  (and the heading error) is unknown while coasting, not the integral of the attitude error.
- ``d`` keeps the prediction unbiased: the EKF's roll/pitch are good to ~0.5 deg, i.e. ~0.09 m/s^2
  of ``a_T``, which would otherwise go into ``e`` (hence into the wind) or into the velocity.

Measurements:

- The accelerometer's body x/y: a multirotor's accelerometer sees the drag there, ``f_xy = (R^T
  D)_xy``, so with the drag's vertical part ``D_d = -c vz`` the two equations solve for the NED
  drag ``(D_n, D_e)`` (exact at any tilt: at 27 deg, a 5 m/s wind, rotating ``f_xy`` by the
  attitude alone reads 11 % less). That is a direct, noisy measurement of ``e`` (SIH: 0.35 / 1.2
  m/s^2 per sample on x / y). Its innovation is averaged over ``accel_fuse_samples`` samples and
  fused at that rate (50 Hz) with the variance of the mean (from the noise density), which equals
  fusing every sample for a slowly varying ``e`` at a fraction of the cost; the covariance is
  propagated in closed form at the same rate (the process model is linear and its covariance
  does not depend on the inputs).
  The noise density is the error's at the drag's time scales (seconds), not the white noise's:
  PX4's HIGHRES_IMU is the IMU minus EKF2's accelerometer bias estimate
  (src/modules/mavlink/streams/HIGHRES_IMU.hpp: ``accel = delta_velocity / dt - accel_bias``), and
  that estimate wanders with EKF2's attitude error. Measured on real PX4 SIH hovers (the body x/y
  reading minus the true drag): per sample 0.35 / 1.2 m/s^2 (white: 0.022 / 0.076 m/s^2 over 1 s),
  but 0.023-0.038 / 0.12-0.15 m/s^2 over 1 s and 0.018-0.024 / 0.07-0.09 m/s^2 over 5 s, i.e. 2-3x
  the white level at 5 s. Fused as white at the sample noise, that wander went into ``e``, which
  the controller feeds forward (``ext_accel``) as a force: 0.05-0.11 m/s^2 RMS of false force on
  the worse axis (replays of 6 real-PX4 hovers); with the densities at ~3x the white level (0.1 /
  0.3), 0.03-0.10 (10-40 % less), the position and velocity as good, and the wind tracked as well
  (the sim's 5 m/s and gusty flights).
  The *raw* accelerometer x/y is used, not corrected by the EKF's x/y bias states: the EKF has
  no wind, so those states take the wind's drag (a 2 m/s wind: 0.38 m/s^2) and move with the
  attitude's tuning (random walk 0.04 m/s^2/sqrt(s)). A constant accelerometer bias ``b`` is
  absorbed by ``d`` and the wind together (no drift); it reads as a wind of ``b / c``.
- GPS position: lat/lon to local NED metres about the origin by PX4's azimuthal equidistant
  projection (``MapProjection::project``, the one PX4 SIH's GPS and PX4's local frame use). An
  equirectangular projection would do within a few km north/south, but east of the origin its
  parallels leave the tangent plane by ``e^2 tan(lat) / (2 R)`` (at 47 deg, 10 km east: 8.5 m
  north), so it is not used.
- GPS velocity from ground speed and course (NaN course: not fused; ``convert.feed_gps``).
- Noise: the receiver's reported accuracy (``h_acc_m``, ``vel_acc_m_s``) times ``gps_acc_scale``,
  floored at the configured noise (the configured noise when it reports none). Receivers report
  conservatively: PX4 SIH says eph 0.9 m and 0.4 m/s for a white noise of 0.2 m and 0.06-0.08
  m/s; taken as they are, the GPS would weigh 20x (position) and 30x (velocity) too little. A
  degraded fix reported as such is still de-weighted by as much. (SIH's noise, measured on real
  PX4 v1.17 flights against its truth: white at 8 Hz, no correlation over 10 s, 0.20 m north but
  0.135 m east, since sensor_gps_sim adds its 0.2 m to the longitude without cos(lat); velocity
  0.058 / 0.074 m/s. Weighing the velocity at that, not at 0.08, replayed worse.)
- Gating: the position pair (north, east) as one 2-dof chi-square test (``gate_chi2_2dof``), the
  velocity pair likewise; rejected fixes are counted by reason (``gps_rejected``). A position
  gated for ``gps_reset_s`` in a row (sane fixes only: the GPS moved, or the filter drifted), or
  the first fix after coasting longer than ``max_coast_s`` out of the gate, re-anchors the
  position (and a velocity gated as long, the velocity) on GPS (``gps_resets``).
- At rest on the ground (the EKF's ground lock or PX4 disarmed on the ground) the velocity is
  held at 0.

Wind = ``v - v_air`` with ``v_air = -e / c``, i.e. ``v + e / c`` (NaN on the ground, where the
accelerometer sees the ground, not the air). ``c`` is the configured drag per unit mass
(``EkfParams.drag_coeff_1_s``); it is not identified here (:attr:`drag_xy_1_s` says which value
is used, :attr:`drag_xy_learnt` that it was not learnt).

Known limits: the heading is the EKF's (PX4's heading taken on the ground, then the integrated
gyro), and a heading error turns the measured drag, so the wind's direction is off by it (a
5 deg heading error in a 5 m/s wind: 0.44 m/s across the wind); the position and velocity are not
affected in steady flight (the GPS and ``d`` absorb it) and in manoeuvres only briefly. Gusts are
air motion the accelerometer cannot tell from the vehicle's: while coasting they move the vehicle
unseen.

Performance: ~3 µs per IMU sample in CPython (``bench/bench_estimator.py``): scalar code, the mean
propagated per sample in closed form (coefficients cached per dt), the covariance every
``accel_fuse_samples`` samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from math import cos, expm1, sin, sqrt

EARTH_RADIUS_M = 6371000.0  # PX4 CONSTANTS_RADIUS_OF_EARTH (its map projection's sphere)
_NAN = float("nan")
_INF = float("inf")

# GPS rejection reasons (HorizontalHealth.gps_rejected keys)
REJECT_REASONS = ("non_finite", "invalid", "no_fix", "out_of_order", "inaccurate", "jump", "velocity")


@dataclass(frozen=True)
class HorizontalParams:
    """The horizontal channel's tunables (units in the names; ``rt_hz`` = per sqrt(Hz)). Built from
    the EKF's parameters by ``models.horizontal_params`` (``EkfParams.horiz_*``)."""

    drag_1_s: float = 1.0  # linear drag / mass (PX4 SIH: SIH_KDV 1 N/(m/s) on 1 kg)
    vel_noise_m_s2_rt_hz: float = 0.03  # unmodelled acceleration (thrust direction noise, ...)
    ext_rw_m_s3_rt_hz: float = 0.03  # e's random walk: drag x the wind's change (calm air) ...
    ext_rw_max_scale: float = 100.0  # ... its variance scaled up to this in gusts, from the GPS
    ext_rw_adapt_fixes: float = 5.0  # velocity's NIS low-passed over this many fixes
    offset_rw_m_s3_rt_hz: float = 0.05  # d's random walk: the EKF's attitude error wandering
    # body x/y accelerometer error density at the drag's time scales: ~3x the white noise's (SIH:
    # 0.5 / 1.7 m/s^2 per raw sample at 250 Hz: 0.032 / 0.107), for PX4's wandering bias correction
    accel_noise_x_m_s2_rt_hz: float = 0.1
    accel_noise_y_m_s2_rt_hz: float = 0.3
    accel_fuse_samples: int = 5  # accelerometer innovation averaged over this many IMU samples
    accel_reopen_chi2: float = 25.0  # its innovation beyond this (5 sigma): e's variance reopened
    ext_step_tau_s: float = 0.2  # ... the innovation low-passed over this for that test
    gps_pos_meas_m: float = 0.2  # GPS horizontal position noise (SIH: 0.2 m white), the floor
    gps_vel_meas_n_m_s: float = 0.06  # GPS velocity noise, north / east (SIH: 0.06 / 0.077 m/s)
    gps_vel_meas_e_m_s: float = 0.077
    gps_acc_scale: float = 0.2  # the receiver's reported accuracy -> noise std (floored above)
    gps_max_h_acc_m: float = 10.0  # a fix reporting worse than this is not fused ("inaccurate")
    gps_min_fix_type: int = 3  # GPS_FIX_TYPE: 3 = 3D
    gps_max_latency_s: float = 0.2  # a fix older than the state by up to this is compensated with v
    gate_chi2_2dof: float = 13.82  # 99.9 %, for the position pair and the velocity pair
    gps_reset_s: float = 3.0  # position gated this long in a row: re-anchored on GPS
    gps_vel_reopen_s: float = 0.5  # velocity gated this long in a row: its variance reopened, fused
    valid_pos_std_m: float = 2.0  # valid only while the position's std (2-D) is below this
    max_coast_s: float = 15.0  # ... and the last fused fix is at most this old
    init_ext_sigma_m_s2: float = 1.0
    init_offset_sigma_m_s2: float = 0.3
    rest_vel_meas_m_s: float = 0.02  # at rest on the ground: velocity 0 to within this
    # the heading's error (the EKF's: PX4's on the ground, then the gyro), as a velocity noise of
    # this correlation time while accelerating: (sigma |a|)^2 tau (PX4 SIH's EKF2 heading: ~0.1 rad)
    heading_sigma_rad: float = 0.1
    heading_tau_s: float = 1.0
    max_dt_s: float = 0.05  # an IMU step longer than this (a gap) is not a regular step

    def __post_init__(self) -> None:
        for name in ("drag_1_s", "accel_noise_x_m_s2_rt_hz", "accel_noise_y_m_s2_rt_hz", "gps_pos_meas_m",
                     "gps_vel_meas_n_m_s", "gps_vel_meas_e_m_s", "gate_chi2_2dof", "valid_pos_std_m",
                     "rest_vel_meas_m_s", "max_dt_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"horizontal parameter {name} must be > 0, got {v!r}")
        if int(self.accel_fuse_samples) != self.accel_fuse_samples or self.accel_fuse_samples < 1:
            raise ValueError("horizontal parameter accel_fuse_samples must be an integer >= 1")


def ned_from_geodetic(lat0_deg: float, lon0_deg: float, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """(north, east) m of (lat, lon) about (lat0, lon0): PX4's azimuthal equidistant projection
    (src/lib/geo/geo.cpp, MapProjection::project), the inverse of the sim's ``ned_to_geodetic``."""
    la0, la = math.radians(lat0_deg), math.radians(lat_deg)
    dlon = math.radians(lon_deg - lon0_deg)
    s0, c0 = sin(la0), cos(la0)
    s1, c1 = sin(la), cos(la)
    cd = cos(dlon)
    arg = s0 * s1 + c0 * c1 * cd
    arg = 1.0 if arg > 1.0 else -1.0 if arg < -1.0 else arg
    c = math.acos(arg)
    k = c / sin(c) if c > 1e-12 else 1.0
    return k * (c0 * s1 - s0 * c1 * cd) * EARTH_RADIUS_M, k * c1 * sin(dlon) * EARTH_RADIUS_M


def _coefs(c: float, T: float) -> tuple[float, float, float, float]:
    """The process model's closed form over T (no noise): with u = a_T + e + d held,
    p += v T + u gam, v += u beta, e -= u m; (eps, m = 1 - eps, beta, gam)."""
    ct = c * T
    if ct < 1e-9:
        return 1.0, 0.0, T, 0.5 * T * T
    m = -expm1(-ct)
    beta = m / c
    return 1.0 - m, m, beta, (T - beta) / c


def _cov_predict(P: list[float], T: float, eps: float, m: float, beta: float, gam: float,
                 qv: float, qe: float, qd: float) -> list[float]:
    """F P F^T + Q T for one axis, P the upper triangle of [p, v, e, d] (10 values), F the closed
    form: rows [1 T gam gam], [0 1 beta beta], [0 0 eps -m], [0 0 0 1]."""
    p00, p01, p02, p03, p11, p12, p13, p22, p23, p33 = P
    s0 = p02 + p03
    s1 = p12 + p13
    s2 = p22 + p23
    s3 = p23 + p33
    m00 = p00 + T * p01 + gam * s0
    m01 = p01 + T * p11 + gam * s1
    m02 = p02 + T * p12 + gam * s2
    m03 = p03 + T * p13 + gam * s3
    m11 = p11 + beta * s1
    m12 = p12 + beta * s2
    m13 = p13 + beta * s3
    m22 = eps * p22 - m * p23
    m23 = eps * p23 - m * p33
    q02 = m02 + m03
    q12 = m12 + m13
    return [m00 + T * m01 + gam * q02, m01 + beta * q02, eps * m02 - m * m03, m03,
            m11 + beta * q12 + qv * T, eps * m12 - m * m13, m13,
            eps * m22 - m * m23 + qe * T, m23, p33 + qd * T]


# P upper-triangle index of (i, j)
_IX = ((0, 1, 2, 3), (1, 4, 5, 6), (2, 5, 7, 8), (3, 6, 8, 9))


def _update(x: list[float], o: int, P: list[float], k: int, y: float, s: float) -> list[float]:
    """Scalar update of the axis at x[o:o+4] measuring state k (H = unit vector), innovation y,
    innovation variance s (P[k][k] + R); returns the new P (standard form on the upper
    triangle: exact for the optimal gain, and it keeps P symmetric)."""
    r = _IX[k]
    h0, h1, h2, h3 = P[r[0]], P[r[1]], P[r[2]], P[r[3]]
    i = 1.0 / s
    g = y * i
    x[o] += h0 * g
    x[o + 1] += h1 * g
    x[o + 2] += h2 * g
    x[o + 3] += h3 * g
    a0, a1, a2, a3 = h0 * i, h1 * i, h2 * i, h3 * i
    p00, p01, p02, p03, p11, p12, p13, p22, p23, p33 = P
    return [p00 - a0 * h0, p01 - a0 * h1, p02 - a0 * h2, p03 - a0 * h3, p11 - a1 * h1, p12 - a1 * h2,
            p13 - a1 * h3, p22 - a2 * h2, p23 - a2 * h3, p33 - a3 * h3]


def _reopen(P: list[float], k: int, var: float) -> list[float]:
    """P with ``var`` added to state k's variance."""
    P = list(P)
    P[_IX[k][k]] += var
    return P


def _anchor(P: list[float], k: int, var: float) -> list[float]:
    """P with state k's row and column cleared and its variance set (re-anchored on a measurement)."""
    P = list(P)
    for i in _IX[k]:
        P[i] = 0.0
    P[_IX[k][k]] = var
    return P


class HorizontalFilter:
    """See the module docstring. Outputs: :meth:`output`, :meth:`health`."""

    def __init__(self, params: HorizontalParams | None = None) -> None:
        self.p = p = params or HorizontalParams()
        self._c = p.drag_1_s
        self._qv = p.vel_noise_m_s2_rt_hz ** 2
        self._qe = p.ext_rw_m_s3_rt_hz ** 2
        self._qd = p.offset_rw_m_s3_rt_hz ** 2
        self._qax = p.accel_noise_x_m_s2_rt_hz ** 2
        self._qay = p.accel_noise_y_m_s2_rt_hz ** 2
        self._n_fuse = int(p.accel_fuse_samples)
        self._r_rest = p.rest_vel_meas_m_s ** 2
        self._qpsi = p.heading_sigma_rad ** 2 * p.heading_tau_s
        self._reopen = p.accel_reopen_chi2
        self._max_scale = p.ext_rw_max_scale
        self._nis_alpha = 1.0 / max(1.0, p.ext_rw_adapt_fixes)
        self._step_tau = p.ext_step_tau_s
        self._init_pee = p.init_ext_sigma_m_s2 ** 2
        self._dt_c = -1.0  # the dt the cached step coefficients are for
        self._k_c = (1.0, 0.0, 0.0, 0.0)
        self.gps_fused = 0
        self.gps_rejected = dict.fromkeys(REJECT_REASONS, 0)
        self.gps_resets = 0
        self.vel_fused = 0
        self.ext_reopened = 0  # the external acceleration's variance reopened by a step of the drag
        self.vel_reopened = 0  # the velocity's variance reopened after gps_vel_reopen_s gated
        self.diverged = 0  # non-finite state or input: forgotten, re-anchored on the next fix
        self._reanchor_next = False
        self.reset()

    def reset(self) -> None:
        """Forget the estimate (the counters stay); the next sane GPS fix initialises again."""
        self.initialised = False
        self.origin: tuple[float, float] | None = None  # (lat_deg, lon_deg) of the local origin
        self._x = [0.0] * 8  # pn vn en dn pe ve ee de
        self._Pn = [0.0] * 10
        self._Pe = [0.0] * 10
        self._t_us: int | None = None  # the state's time (the last IMU sample's)
        self._t_fused_us: int | None = None  # the last fix fused
        self._t_gps_us: int | None = None  # the last fix accepted for checking
        self._rej_pos_since: int | None = None
        self._rej_vel_since: int | None = None
        self._acc = [0.0, 0.0, 0.0, 0]  # accel innovation sums n, e; their time; samples
        self._cov_T = 0.0  # time the covariance has not been propagated over yet
        self._u2dt = 0.0  # integral of |predicted acceleration|^2 over that time
        self._lp_n = self._lp_e = 0.0  # the accelerometer's innovation, low-passed
        self._nis_v_lp = 2.0  # the GPS velocity's NIS, low-passed
        self.ext_rw_scale = 1.0  # e's random walk (variance) scale, adapted to the air (gusts)
        self._cps = 1.0
        self._sps = 0.0
        self.on_ground = False
        self.inn_gps = (_NAN, _NAN, _NAN, _NAN)  # north, east position; north, east velocity
        self.nis_gps = (_NAN, _NAN)  # position pair, velocity pair (2 dof)

    # --- the IMU step (hot path) ---------------------------------------------------------------

    def imu(self, t_us: int, ax: float, ay: float, az: float, roll: float, pitch: float, yaw: float,
            b_az: float, vz: float, at_rest: bool, on_ground: bool) -> None:
        """One IMU sample: body FRD specific force (raw), the EKF's roll, pitch, heading (rad), its
        accelerometer z bias, NED vertical speed; ``at_rest``: PX4 says disarmed on the ground (the
        velocity is held at 0); ``on_ground``: that, or held on the take-off ground (no wind)."""
        if not self.initialised:
            return
        t0 = self._t_us
        self._t_us = t_us
        if t0 is None:
            return
        dt = (t_us - t0) * 1e-6
        if dt <= 0.0:
            if dt < 0.0:  # PX4's clock restarted (the EKF only steps in order otherwise): re-referenced
                self._shift_clock(t_us - t0)
            return
        c = self._c
        if dt == self._dt_c:
            _eps, m, beta, gam = self._k_c
        else:
            _eps, m, beta, gam = k = _coefs(c, dt)
            if dt <= self.p.max_dt_s:
                self._dt_c = dt
                self._k_c = k
        sph = sin(roll)
        cph = cos(roll)
        sth = sin(pitch)
        cth = cos(pitch)
        sps = sin(yaw)
        cps = cos(yaw)
        self._cps = cps
        self._sps = sps
        # R (body FRD -> NED, ZYX): the rows' entries used here
        r00 = cth * cps
        r01 = sph * sth * cps - cph * sps
        r02 = cph * sth * cps + sph * sps
        r10 = cth * sps
        r11 = sph * sth * sps + cph * cps
        r12 = cph * sth * sps - sph * cps
        r22 = cph * cth
        pn, vn, en, dn, pe, ve, ee, de = self._x
        # the accelerometer x/y: the drag's body x/y; with its vertical part -c vz, solved for NED
        # ([R00 R10; R01 R11] (D_n, D_e) = f_xy - D_d (R20, R21); its determinant is R22)
        dd = -c * vz
        bx = ax + dd * sth  # f_x - D_d R20 (R20 = -sin(pitch))
        by = ay - dd * sph * cth  # f_y - D_d R21
        if r22 < 0.2:  # beyond ~78 deg of tilt: no drag measurement
            zn = ze = _NAN
        else:
            zn = (r11 * bx - r10 * by) / r22
            ze = (r00 * by - r01 * bx) / r22
        # the thrust: accelerometer z (bias-corrected) minus the drag's body-z part, tilted into NED
        ft = az - b_az - (r02 * en + r12 * ee + r22 * dd)
        un = r02 * ft + en + dn
        ue = r12 * ft + ee + de
        chk = un + ue
        if chk - chk != 0.0:  # a non-finite input (or state): forget, re-anchor on the next fix
            self._diverged()
            return
        pn += vn * dt + un * gam
        vn += un * beta
        en -= un * m
        pe += ve * dt + ue * gam
        ve += ue * beta
        ee -= ue * m
        self._x = [pn, vn, en, dn, pe, ve, ee, de]
        self._cov_T += dt
        self._u2dt += (un * un + ue * ue) * dt
        acc = self._acc
        if zn == zn:
            acc[0] += zn - en
            acc[1] += ze - ee
            acc[2] += dt
            acc[3] += 1
        self.on_ground = on_ground
        if acc[3] >= self._n_fuse or self._cov_T > 0.1:
            self._fuse_accel(at_rest)

    def _shift_clock(self, jump_us: int) -> None:
        """Move every stored time onto the new clock (the coasting time runs on)."""
        if self._t_fused_us is not None:
            self._t_fused_us += jump_us
        if self._t_gps_us is not None:
            self._t_gps_us += jump_us
        if self._rej_pos_since is not None:
            self._rej_pos_since += jump_us
        if self._rej_vel_since is not None:
            self._rej_vel_since += jump_us

    def _predict_cov(self) -> None:
        T = self._cov_T
        if T <= 0.0:
            return
        self._cov_T = 0.0
        eps, m, beta, gam = _coefs(self._c, T)
        # the heading's uncertainty turns the acceleration: a velocity noise while manoeuvring
        qv = self._qv + self._qpsi * self._u2dt / T
        self._u2dt = 0.0
        qe, qd = self._qe * self.ext_rw_scale, self._qd
        self._Pn = _cov_predict(self._Pn, T, eps, m, beta, gam, qv, qe, qd)
        self._Pe = _cov_predict(self._Pe, T, eps, m, beta, gam, qv, qe, qd)

    def _fuse_accel(self, at_rest: bool) -> None:
        """The averaged accelerometer innovation (the drag, a measurement of e) and, at rest, v = 0."""
        self._predict_cov()
        acc = self._acc
        x = self._x
        n = acc[3]
        if n:
            T = acc[2]
            cps, sps = self._cps, self._sps
            qx, qy = self._qax, self._qay
            c2, s2 = cps * cps, sps * sps
            # variance of the mean of n samples over T: density^2 / T, body x/y turned by the heading
            yn, ye = acc[0] / n, acc[1] / n
            rn = (c2 * qx + s2 * qy) / T
            re = (s2 * qx + c2 * qy) / T
            # a step of the drag (the take-off into a wind, a gust front) the random walk cannot
            # follow: the innovation, low-passed (tau ext_step_tau_s), far out of its gate reopens
            # e's variance by its size (at once when one mean alone is that far out)
            a = T / self._step_tau
            a = 1.0 if a > 1.0 else a
            lpn = self._lp_n + a * (yn - self._lp_n)
            lpe = self._lp_e + a * (ye - self._lp_e)
            k = a / (2.0 - a)
            gate = self._reopen
            pn7, pe7 = self._Pn[7], self._Pe[7]
            if lpn * lpn > gate * (pn7 + k * rn) or yn * yn > gate * (pn7 + rn):
                self._Pn = _reopen(self._Pn, 2, max(lpn * lpn, yn * yn))
                self.ext_reopened += 1
                lpn = 0.0
            if lpe * lpe > gate * (pe7 + k * re) or ye * ye > gate * (pe7 + re):
                self._Pe = _reopen(self._Pe, 2, max(lpe * lpe, ye * ye))
                self.ext_reopened += 1
                lpe = 0.0
            self._lp_n, self._lp_e = lpn, lpe
            self._Pn = _update(x, 0, self._Pn, 2, yn, self._Pn[7] + rn)
            self._Pe = _update(x, 4, self._Pe, 2, ye, self._Pe[7] + re)
            acc[0] = acc[1] = acc[2] = 0.0
            acc[3] = 0
        if self.on_ground:  # held by the ground: the wind's drag is unknown until the take-off
            if self._Pn[7] < self._init_pee:
                self._Pn = _reopen(self._Pn, 2, self._init_pee - self._Pn[7])
            if self._Pe[7] < self._init_pee:
                self._Pe = _reopen(self._Pe, 2, self._init_pee - self._Pe[7])
        if at_rest:
            r = self._r_rest
            self._Pn = _update(x, 0, self._Pn, 1, -x[1], self._Pn[4] + r)
            self._Pe = _update(x, 4, self._Pe, 1, -x[5], self._Pe[4] + r)
        chk = sum(x) + self._Pn[0] + self._Pn[4] + self._Pe[0] + self._Pe[4]
        if chk - chk != 0.0 or self._Pn[0] <= 0.0 or self._Pe[0] <= 0.0:
            self._diverged()

    def _diverged(self) -> None:
        self.diverged += 1
        self.reset()
        self._reanchor_next = True  # the next fix re-anchors: counted as a reset

    # --- GPS ------------------------------------------------------------------------------------

    def gps(self, t_us: int, fix_type: int, lat_deg: float, lon_deg: float, vn_m_s: float, ve_m_s: float,
            h_acc_m: float = _NAN, vel_acc_m_s: float = _NAN) -> str:
        """One GPS fix (velocity north/east m/s, NaN: unknown). Returns "" when its position was
        fused (or initialised the channel), else the reason it was not (counted)."""
        p = self.p
        s = lat_deg + lon_deg
        if s - s != 0.0:
            return self._reject("non_finite")
        if fix_type < p.gps_min_fix_type:
            return self._reject("no_fix")
        if not (-90.0 <= lat_deg <= 90.0 and -180.0 <= lon_deg <= 180.0) or (lat_deg == 0.0 and lon_deg == 0.0):
            return self._reject("invalid")
        if self._t_gps_us is not None and t_us <= self._t_gps_us:
            return self._reject("out_of_order")  # (after a PX4 reboot: until the IMU re-references the clock)
        if h_acc_m == h_acc_m and not h_acc_m <= p.gps_max_h_acc_m:
            return self._reject("inaccurate")
        self._t_gps_us = t_us
        sp = p.gps_pos_meas_m
        if h_acc_m == h_acc_m and h_acc_m * p.gps_acc_scale > sp:
            sp = h_acc_m * p.gps_acc_scale
        r_pos = sp * sp
        vel_ok = (vn_m_s + ve_m_s) - (vn_m_s + ve_m_s) == 0.0
        svn, sve = p.gps_vel_meas_n_m_s, p.gps_vel_meas_e_m_s
        if vel_acc_m_s == vel_acc_m_s:
            sv = vel_acc_m_s * p.gps_acc_scale
            svn, sve = max(svn, sv), max(sve, sv)
        rvn, rve = svn * svn, sve * sve
        if not self.initialised:
            self._initialise(t_us, lat_deg, lon_deg, vn_m_s if vel_ok else 0.0, ve_m_s if vel_ok else 0.0,
                             r_pos, rvn if vel_ok else 1.0, rve if vel_ok else 1.0)
            return ""
        self._predict_cov()
        xn, xe = ned_from_geodetic(self.origin[0], self.origin[1], lat_deg, lon_deg)
        x = self._x
        lat = 0.0
        if self._t_us is not None:
            lat = (self._t_us - t_us) * 1e-6
            lat = 0.0 if lat < 0.0 else p.gps_max_latency_s if lat > p.gps_max_latency_s else lat
        # position (the fix is `lat` old: compared with where the state was then)
        yn = xn - (x[0] - x[1] * lat)
        ye = xe - (x[4] - x[5] * lat)
        sn = self._Pn[0] + r_pos
        se = self._Pe[0] + r_pos
        nis = yn * yn / sn + ye * ye / se
        self.inn_gps = (yn, ye, self.inn_gps[2], self.inn_gps[3])
        self.nis_gps = (nis, self.nis_gps[1])
        out = ""
        if nis > p.gate_chi2_2dof:
            since = self._rej_pos_since
            if since is None:
                self._rej_pos_since = since = t_us
            coast = self.coasting_s()
            if t_us - since >= p.gps_reset_s * 1e6 or coast > p.max_coast_s:
                # gated for long with sane fixes: the GPS moved (or the filter drifted): re-anchor
                x[0] = xn + x[1] * lat
                x[4] = xe + x[5] * lat
                self._Pn = _anchor(self._Pn, 0, r_pos)
                self._Pe = _anchor(self._Pe, 0, r_pos)
                self.gps_resets += 1
                self._rej_pos_since = None
                self._fused(t_us)
            else:
                out = self._reject("jump")
        else:
            self._rej_pos_since = None
            self._Pn = _update(x, 0, self._Pn, 0, yn, sn)
            self._Pe = _update(x, 4, self._Pe, 0, ye, se)
            self._fused(t_us)
        if vel_ok:
            self._velocity(t_us, vn_m_s, ve_m_s, rvn, rve)
        return out

    def _velocity(self, t_us: int, vn: float, ve: float, rvn: float, rve: float) -> None:
        x = self._x
        yn = vn - x[1]
        ye = ve - x[5]
        sn = self._Pn[4] + rvn
        se = self._Pe[4] + rve
        nis = yn * yn / sn + ye * ye / se
        self.inn_gps = (self.inn_gps[0], self.inn_gps[1], yn, ye)
        self.nis_gps = (self.nis_gps[0], nis)
        # gusty air: the velocity's NIS (2 dof: 2 on average when the model holds), low-passed, drives
        # e's random walk (variance x1 .. x ext_rw_max_scale) to what the GPS shows: multiplied by
        # (NIS / 2)^alpha on every fix, so it settles where the NIS is consistent again
        a = self._nis_alpha
        lp = self._nis_v_lp + a * ((nis if nis < 50.0 else 50.0) - self._nis_v_lp)
        self._nis_v_lp = lp
        sc = self.ext_rw_scale * (0.5 * lp) ** a
        self.ext_rw_scale = 1.0 if sc < 1.0 else self._max_scale if sc > self._max_scale else sc
        if nis > self.p.gate_chi2_2dof:
            since = self._rej_vel_since
            if since is None:
                self._rej_vel_since = since = t_us
            if t_us - since < self.p.gps_vel_reopen_s * 1e6:
                self.gps_rejected["velocity"] += 1
                return
            # gated for long: the model, not the GPS, is wrong (a gust, a manoeuvre the heading
            # error turned): the velocity's variance reopens by the innovation and the fix is fused
            self._Pn = _reopen(self._Pn, 1, yn * yn)
            self._Pe = _reopen(self._Pe, 1, ye * ye)
            sn = self._Pn[4] + rvn
            se = self._Pe[4] + rve
            self.vel_reopened += 1
        self._rej_vel_since = None
        self._Pn = _update(x, 0, self._Pn, 1, yn, sn)
        self._Pe = _update(x, 4, self._Pe, 1, ye, se)
        self.vel_fused += 1

    def _initialise(self, t_us: int, lat: float, lon: float, vn: float, ve: float, r_pos: float, rvn: float,
                    rve: float) -> None:
        p = self.p
        self.origin = (lat, lon)
        self._x = [0.0, vn, 0.0, 0.0, 0.0, ve, 0.0, 0.0]
        se = p.init_ext_sigma_m_s2 ** 2
        sd = p.init_offset_sigma_m_s2 ** 2
        self._Pn = [r_pos, 0.0, 0.0, 0.0, rvn, 0.0, 0.0, se, 0.0, sd]
        self._Pe = [r_pos, 0.0, 0.0, 0.0, rve, 0.0, 0.0, se, 0.0, sd]
        self._acc = [0.0, 0.0, 0.0, 0]
        self._cov_T = 0.0
        self._u2dt = 0.0
        self.initialised = True
        if self._reanchor_next:
            self.gps_resets += 1
            self._reanchor_next = False
        self._fused(t_us)

    def _fused(self, t_us: int) -> None:
        self.gps_fused += 1
        self._t_fused_us = t_us

    def _reject(self, reason: str) -> str:
        self.gps_rejected[reason] += 1
        return reason

    # --- outputs --------------------------------------------------------------------------------

    @property
    def drag_xy_1_s(self) -> float:
        """The horizontal drag per unit mass the wind is computed with (1/s)."""
        return self._c

    drag_xy_learnt = False  # drag_xy_1_s is the configured value, not identified in flight

    def coasting_s(self) -> float:
        """Time since the last fused fix (the IMU's time), inf before any."""
        if self._t_fused_us is None:
            return _INF
        if self._t_us is None:
            return 0.0
        d = (self._t_us - self._t_fused_us) * 1e-6
        return d if d > 0.0 else 0.0

    def pos_std_m(self) -> float:
        """The position's 2-D standard deviation (sqrt(P_nn + P_ee)), m."""
        if not self.initialised:
            return _INF
        return sqrt(max(0.0, self._Pn[0] + self._Pe[0]))

    def vel_std_m_s(self) -> float:
        if not self.initialised:
            return _INF
        return sqrt(max(0.0, self._Pn[4] + self._Pe[4]))

    def valid(self) -> bool:
        return (self.initialised and self._t_us is not None and self.pos_std_m() < self.p.valid_pos_std_m
                and self.coasting_s() <= self.p.max_coast_s)

    def output(self) -> tuple[float, float, float, float, float, float, float, float]:
        """(x, y, vx, vy, ext_x, ext_y, wind_x, wind_y), NED; NaN (ext 0) before the first fix, wind
        NaN at rest on the ground."""
        if not self.initialised:
            return (_NAN, _NAN, _NAN, _NAN, 0.0, 0.0, _NAN, _NAN)
        pn, vn, en, _dn, pe, ve, ee, _de = self._x
        if self.on_ground:
            wn = we = _NAN
        else:
            ic = 1.0 / self._c
            wn, we = vn + en * ic, ve + ee * ic
        return (pn, pe, vn, ve, en, ee, wn, we)

    def offset_ned_m_s2(self) -> tuple[float, float]:
        """d: the EKF's attitude error (and accelerometer bias) as horizontal acceleration."""
        return (self._x[3], self._x[7])

    def covariance(self) -> tuple[list[float], list[float]]:
        """(north, east) upper triangles of [p, v, e, d] (10 values each), propagated to now."""
        self._predict_cov()
        return list(self._Pn), list(self._Pe)

    def health(self) -> dict[str, object]:
        """The fields of schemas.messages.HorizontalHealth."""
        return {"valid": self.valid(), "coasting_s": self.coasting_s(), "pos_std_m": self.pos_std_m(),
                "vel_std_m_s": self.vel_std_m_s(), "gps_fused": self.gps_fused,
                "gps_rejected": dict(self.gps_rejected), "gps_resets": self.gps_resets}


__all__ = ["EARTH_RADIUS_M", "REJECT_REASONS", "HorizontalFilter", "HorizontalParams", "ned_from_geodetic"]
