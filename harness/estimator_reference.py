"""Dense reference implementations of the estimator's two models (``services.estimator``),
written from the equations with generic numpy matrices: complex-step Jacobians of the process and
measurement functions, the literal Joseph product ``(I-KH) P (I-KH)^T + K R K^T`` (the seed:
``(I-KH) P``) and joint multi-dimensional updates. Independent of the sparse scalar
kernels in ``services/estimator/ekf.py`` and ``services/estimator/vertical.py``; slow; used by the
tests and by ``bench/bench_estimator.py`` to check the kernels (so it lives in the harness, not in
the service).

The default model (15 states, ``DEFAULT_STATES`` order) is the attitude block (8 states, Euler
kinematics with bias-corrected rates, body-velocity drag dynamics, per-axis gyro noise and
accelerometer noise), the yaw rate, and the 6-state vertical channel ``[z, vz, b_az, k_T, b_alt,
b_gps]`` in its two process models: ``accel`` (the rotated specific force drives vz) and
``thrust`` (the delayed, lagged thrust command times k_T with linear drag drives vz; the
accelerometer z is then a measurement of that model), the ground pseudo-measurements
(``ground_lock``: z = 0 and vz = 0; ``at_rest``: vz = 0), the altimeter ``z + b_alt`` and the GPS
(altitude ``-(z + b_gps)``, north/east velocity from the body velocity rotated by the heading:
PX4's while ground-locked, then integrated from the bias-corrected body rates). The choice between
the two vertical models, the hold on the take-off ground (from PX4's status and the commanded
thrust) and the rest follow the documented rules (:class:`RefAux`).

Not covered: gates (use data well inside them, or disable the accelerometer/yaw gates with a large
``gate_chi2_1dof``), forced re-acceptance and altimeter jumps, IMU gaps, resets, initialisation.

Convention kept from the kernel (documented, not a textbook choice): in thrust mode the
accelerometer-z innovation is evaluated with the vertical speed from before this step's
prediction (the residual that also drives the model selection), with the lagged thrust and the
attitude after it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from services.estimator.models import EkfParams, vertical_params
from services.estimator.vertical import VerticalParams

# the default model's covariance blocks (state indices)
IA = (0, 1, 6, 7, 8, 9, 10, 11)  # roll, pitch, gyro bias x/y, body vel u/v, accel bias x/y
IV = (3, 4, 5, 12, 13, 14)  # z, vz, accel bias z, thrust gain, altimeter offset, GPS offset
N_DEFAULT = 15


def cjac(f, x, h=1e-30):
    """Complex-step Jacobian of f at x (exact to machine precision for analytic f)."""
    x = np.asarray(x, dtype=complex)
    cols = []
    for k in range(len(x)):
        xk = x.copy()
        xk[k] += 1j * h
        cols.append(np.imag(f(xk)) / h)
    return np.array(cols).T


def kf_update(x, P, y, H, R, joseph):
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    x = x + K @ y
    IKH = np.eye(len(x)) - K @ H
    P = IKH @ P @ IKH.T + K @ R @ K.T if joseph else IKH @ P  # the seed's short form
    return x, P


def ref_seed_step(x, P, imu, prm: EkfParams, alt=None):
    ax, ay, az, p, q, r, ad, gd = imu
    g = prm.gravity_m_s2
    # (1)-(5) with the code's vz += (az + g) dt
    xm = np.array([x[0] + p * gd, x[1] + q * gd, x[2], x[3] + x[4] * ad, x[4] + (az + g) * ad])
    F = np.eye(5)
    F[3, 4] = ad
    Q = np.diag([prm.gyro_noise_rad_s_rt_hz ** 2 * gd, prm.gyro_noise_rad_s_rt_hz ** 2 * gd,
                 prm.yaw_rate_rw_rad_s2_rt_hz ** 2 * gd, prm.z_noise_m_rt_hz ** 2 * ad,
                 prm.accel_noise_m_s2_rt_hz ** 2 * ad])
    Pm = F @ P @ F.T + Q
    # gravity-direction accel update, H_acc, the Kalman equations
    h = np.array([g * math.sin(xm[1]), -g * math.sin(xm[0])])
    H = np.zeros((2, 5))
    H[0, 1] = g * math.cos(xm[1])
    H[1, 0] = -g * math.cos(xm[0])
    x1, P1 = kf_update(xm, Pm, np.array([ax, ay]) - h, H, np.eye(2) * prm.accel_meas_m_s2 ** 2, False)
    Hr = np.zeros((1, 5))
    Hr[0, 2] = 1.0
    x2, P2 = kf_update(x1, P1, np.array([r - x1[2]]), Hr, np.eye(1) * prm.gyro_z_meas_rad_s ** 2, False)
    if alt is not None:
        Ha = np.zeros((1, 5))
        Ha[0, 3] = 1.0
        x2, P2 = kf_update(x2, P2, np.array([alt - x2[3]]), Ha, np.eye(1) * prm.alt_meas_m ** 2, False)
    return x2, P2


@dataclass
class RefAux:
    """The default model's state outside x and P, with the documented rules written out
    independently of ``VerticalFilter`` / ``DefaultEkf``: PX4's status (armed, ever armed), the
    thrust commands, the lagged thrust, the low-passed accelerometer residual, the vertical model
    choice, ground lock and rest, and the heading (for the GPS velocity). The defaults are a fresh
    filter's (no status: not held, not at rest; accel mode, no command, no heading)."""

    ground_lock: bool = False
    at_rest: bool = False
    armed: bool = False
    ever_armed: bool = False
    lag: float = 0.0
    resid_lp: float = 0.0
    ok_since_us: int | None = None
    mode: str = "accel"
    commands: list[tuple[int, float]] = field(default_factory=list)
    heading_rad: float | None = None

    def heading(self, yaw_rad: float) -> None:
        """PX4's heading: taken while on the take-off ground (or as the first one); in flight the
        filter integrates its own."""
        if math.isfinite(yaw_rad) and (self.ground_lock or self.heading_rad is None):
            self.heading_rad = yaw_rad

    def add_thrust(self, t_us: int, thrust: float) -> None:
        """Commands in time order; one more than 1 s older than the newest is PX4's restarted
        clock (the old ones are forgotten), one older by less is out of order (dropped)."""
        if not (math.isfinite(thrust) and 0.0 <= thrust <= 1.0):
            return
        if self.commands and t_us < self.commands[-1][0]:
            if self.commands[-1][0] - t_us < 1_000_000:
                return
            self.commands = []
        self.commands.append((t_us, thrust))

    def command_at(self, t_us: float, vp: VerticalParams) -> float | None:
        """The newest command issued at or before t_us, unless older than thrust_stale_s."""
        older = [c for c in self.commands if c[0] <= t_us]
        if not older or t_us - older[-1][0] > vp.thrust_stale_s * 1e6:
            return None
        return older[-1][1]

    def vehicle_state(self, armed: bool, on_ground: bool | None, x: np.ndarray | None = None) -> None:
        """PX4's status. At rest: disarmed and PX4 says on the ground. Held on the take-off ground:
        from PX4 saying disarmed on the ground before any arming this filter heard of; ``x`` (the
        filter is initialised; changed in place): the height so far was the altimeter's and the
        GPS' offset, z = 0 (the predicted altimeter and GPS altitude unchanged; P is left as it is,
        the ground pseudo-measurement conditions it). The hold ends (for good) once armed and PX4
        says airborne, or in :meth:`choose` once armed with the lagged thrust at thrust_min_model."""
        self.at_rest = (not armed) and on_ground is True
        self.armed = armed
        self.ever_armed = self.ever_armed or armed
        if not armed and on_ground is True and not self.ever_armed and not self.ground_lock:
            self.ground_lock = True
            if x is not None:
                x[13] += x[3]
                x[14] += x[3]
                x[3] = 0.0
        if self.ground_lock and armed and on_ground is False:
            self.ground_lock = False

    def choose(self, t_us: int, dt: float, resid, clipped: bool, vp: VerticalParams) -> bool:
        """Advance the lagged thrust (ending the hold when armed and it reaches thrust_min_model) and
        the residual filter by one IMU step; True: thrust model. ``resid(lag)``: the residual."""
        cmd = self.command_at(t_us - vp.thrust_delay_s * 1e6, vp) if vp.thrust_model else None
        if cmd is not None:
            self.lag += min(dt / vp.thrust_tau_s, 1.0) * (cmd - self.lag)
        if self.ground_lock and self.armed and self.lag >= vp.thrust_min_model:
            self.ground_lock = False  # the take-off: on this very step, whatever PX4's status says
        # the residual needs the lag after this step's update: evaluated by the caller's closure
        self.resid_lp += min(dt / vp.thrust_residual_tau_s, 1.0) * (resid(self.lag) - self.resid_lp)
        ok = (cmd is not None and not clipped and not self.ground_lock and not self.at_rest
              and self.lag >= vp.thrust_min_model and abs(self.resid_lp) < vp.thrust_gate_m_s2)
        if not ok:
            self.ok_since_us = None
            self.mode = "accel"
            return False
        if self.ok_since_us is None:
            self.ok_since_us = t_us
        thrust = t_us - self.ok_since_us >= vp.thrust_settle_s * 1e6
        self.mode = "thrust" if thrust else "accel"
        return thrust


def _embed(n, idx, block):
    out = np.zeros((n, n), dtype=block.dtype)
    for a, i in enumerate(idx):
        for b, j in enumerate(idx):
            out[i, j] = block[a, b]
    return out


def ref_default_step(x, P, imu, prm: EkfParams, alt=None, alt_lat_s=0.0, *, t_us: int = 0,
                     aux: RefAux | None = None, clipped: bool = False, vp: VerticalParams | None = None):
    """One IMU step of the default model (prediction, vertical model and its updates, accelerometer,
    yaw rate, then the altimeter sample ``alt`` measured ``alt_lat_s`` before this IMU sample).

    x = [roll, pitch, r, z, vz, b_az, b_gx, b_gy, u, v, b_ax, b_ay, k_T, b_alt, b_gps]. ``aux`` (updated
    in place) holds the state outside x and P; None: a fresh filter's. ``t_us``: this IMU sample's
    time (thrust commands are looked up with it). ``clipped``: the sample's clip flag."""
    ax, ay, az, p, q, r, ad, gd = imu
    g, c = prm.gravity_m_s2, prm.drag_coeff_1_s
    vp = vp or vertical_params(prm)
    vert = aux if aux is not None else RefAux()
    x = np.asarray(x, dtype=float)
    a_norm = math.sqrt(ax * ax + ay * ay + az * az)
    if prm.accel_range_m_s2 > 0 and a_norm > 0.98 * prm.accel_range_m_s2:
        clipped = True  # at the IMU's range: clipped without the flag
    ph0, th0, vz0 = x[0], x[1], x[4]
    wb0 = (vz0 + math.sin(th0) * x[8] - math.sin(ph0) * math.cos(th0) * x[9]) / (math.cos(ph0) * math.cos(th0))
    if vert.heading_rad is not None:  # Euler kinematics: d(yaw)/dt = (q sin(roll) + r cos(roll)) / cos(pitch)
        vert.heading_rad += ((q - x[7]) * math.sin(ph0) + r * math.cos(ph0)) / math.cos(th0) * gd

    # --- attitude block: Euler kinematics, body velocity with drag (w from vz as an input) ---
    def f_att(xa):
        ph, th, bx, by, u, v, _bax, _bay = xa
        pc, qc = p - bx, q - by
        d = np.array([
            pc + (qc * np.sin(ph) + r * np.cos(ph)) * np.tan(th),
            qc * np.cos(ph) - r * np.sin(ph),
            0.0, 0.0,
            -g * np.sin(th) - c * u - (qc * wb0 - r * v),
            g * np.sin(ph) * np.cos(th) - c * v - (r * u - pc * wb0),
            0.0, 0.0,
        ])
        return xa + gd * d

    xa = x[list(IA)]
    xa_m = f_att(xa).real
    Fa = cjac(f_att, xa)
    ph, th, u_m, v_m = xa_m[0], xa_m[1], xa_m[4], xa_m[5]
    qba_xy = prm.accel_bias_rw_m_s3_rt_hz ** 2
    Qa = np.diag([prm.gyro_noise_rad_s_rt_hz ** 2 * gd, prm.gyro_noise_y_rad_s_rt_hz ** 2 * gd,
                  prm.gyro_bias_rw_rad_s2_rt_hz ** 2 * gd, prm.gyro_bias_rw_rad_s2_rt_hz ** 2 * gd,
                  prm.body_vel_noise_m_s2_rt_hz ** 2 * gd, prm.body_vel_noise_m_s2_rt_hz ** 2 * gd,
                  qba_xy * ad, qba_xy * ad])
    Pa_m = Fa @ P[np.ix_(IA, IA)] @ Fa.T + Qa

    # --- vertical channel ---
    xv = x[list(IV)]

    def a_down(ph_, th_, ba_):
        return -np.sin(th_) * ax + np.sin(ph_) * np.cos(th_) * ay + np.cos(ph_) * np.cos(th_) * (az - ba_) + g

    def w_body(vz_):  # body z velocity from vz and the predicted attitude and body velocity
        return (vz_ + np.sin(th) * u_m - np.sin(ph) * np.cos(th) * v_m) / (np.cos(ph) * np.cos(th))

    def f_z_model(xv_, lag):  # the accelerometer z the thrust model predicts
        return -xv_[3] * lag - c * w_body(xv_[1]) + xv_[2]

    thrust = vert.choose(t_us, ad, lambda lag: az - f_z_model(xv, lag), clipped, vp)
    lag = vert.lag

    def f_v(s):
        z, vz, ba, kt, bb, bg = s
        acc = g - np.cos(ph) * np.cos(th) * kt * lag - c * vz if thrust else a_down(ph, th, ba)
        return np.array([z + vz * ad, vz + acc * ad, ba, kt, bb, bg])

    xv_m = f_v(xv).real
    Fv = cjac(f_v, xv)
    J = cjac(lambda e: np.array([a_down(e[0], e[1], xv[2])]), np.array([ph, th]))
    consider = vp.attitude_consider_tau_s * (J @ Pa_m[:2, :2] @ J.T).item()
    if thrust:
        q_vz = vp.thrust_model_noise_m_s2_rt_hz ** 2 * ad
    else:
        q_vz = (vp.accel_noise_m_s2_rt_hz ** 2 + (vp.clip_accel_noise_m_s2_rt_hz ** 2 if clipped else 0.0)
                + consider) * ad + (vz0 * vz0 if clipped else 0.0)
    # the altimeter offset's ground random walk only while held and disarmed
    rw_alt = vp.alt_offset_rw_ground_m_rt_hz if vert.ground_lock and not vert.armed else vp.alt_offset_rw_m_rt_hz
    Qv = np.diag([vp.z_noise_m_rt_hz ** 2 * ad, q_vz, vp.accel_bias_rw_m_s3_rt_hz ** 2 * ad,
                  vp.thrust_gain_rw_m_s3_rt_hz ** 2 * ad if thrust else 0.0, rw_alt ** 2 * ad,
                  vp.gps_offset_rw_m_rt_hz ** 2 * ad])
    Pv_m = Fv @ P[np.ix_(IV, IV)] @ Fv.T + Qv

    # --- the whole predicted state and covariance (blocks uncoupled) ---
    xm = x.copy()
    xm[list(IA)] = xa_m
    xm[list(IV)] = xv_m
    Pm = np.zeros((N_DEFAULT, N_DEFAULT))
    Pm += _embed(N_DEFAULT, IA, Pa_m)
    Pm += _embed(N_DEFAULT, IV, Pv_m)
    Pm[2, 2] = P[2, 2] + prm.yaw_rate_rw_rad_s2_rt_hz ** 2 * gd

    # --- thrust mode: the accelerometer z measures the model (innovation: see the module doc) ---
    if thrust:
        Hv = cjac(lambda s: np.array([f_z_model(s, lag)]), xv_m)
        H = np.zeros((1, N_DEFAULT))
        H[0, list(IV)] = Hv[0]
        y = np.array([az - f_z_model(xv, lag)])
        xm, Pm = kf_update(xm, Pm, y, H, np.eye(1) * vp.accel_z_meas_m_s2 ** 2, True)
    # --- on the ground: z = 0 (ground lock) and vz = 0 (ground lock or at rest), joint ---
    rows, rr = [], []
    if vert.ground_lock:
        rows.append(3)
        rr.append(vp.ground_z_meas_m ** 2)
    if vert.ground_lock or vert.at_rest:
        rows.append(4)
        rr.append(vp.ground_vz_meas_m_s ** 2)
    if rows:
        H = np.zeros((len(rows), N_DEFAULT))
        for k, i in enumerate(rows):
            H[k, i] = 1.0
        xm, Pm = kf_update(xm, Pm, -H @ xm, H, np.diag(rr), True)

    # --- accelerometer x/y (joint 2-D): f_xy = -c [u, v] + [b_ax, b_ay], per-axis noise, de-weighted
    # as |f| leaves g; skipped when clipped or far from g ---
    dev = a_norm - g
    x1, P1 = xm, Pm
    if not clipped and abs(dev) <= prm.accel_norm_skip_m_s2:
        dw = 1.0 + (dev / prm.accel_norm_deweight_m_s2) ** 2
        H = np.zeros((2, N_DEFAULT))
        H[0, 8] = H[1, 9] = -c
        H[0, 10] = H[1, 11] = 1.0
        R = np.diag([prm.accel_meas_m_s2 ** 2 * dw, prm.accel_meas_y_m_s2 ** 2 * dw])
        x1, P1 = kf_update(xm, Pm, np.array([ax, ay]) - H @ xm, H, R, True)
    Hr = np.zeros((1, N_DEFAULT))
    Hr[0, 2] = 1.0
    x2, P2 = kf_update(x1, P1, np.array([r - x1[2]]), Hr, np.eye(1) * prm.gyro_z_meas_rad_s ** 2, True)
    if alt is not None:
        Ha = np.zeros((1, N_DEFAULT))
        Ha[0, 3] = 1.0
        Ha[0, 4] = -alt_lat_s
        Ha[0, 13] = 1.0
        x2, P2 = kf_update(x2, P2, np.array([alt - (Ha @ x2)[0]]), Ha, np.eye(1) * vp.alt_meas_m ** 2, True)
    return x2, P2


def ref_default_gps(x, P, prm: EkfParams, alt_msl_m=None, vn_m_s=None, ve_m_s=None, heading_rad=None,
                    vp: VerticalParams | None = None):
    """A GPS fix on the default model: the altitude ``-alt_msl = z + b_gps``; the north/east velocity
    (joint 2-D) is the first two rows of R(roll, pitch, heading) (u, v, w), with w from vz (an input,
    as for the attitude prediction), linearised in u and v only."""
    vp = vp or vertical_params(prm)
    x = np.asarray(x, dtype=float)
    if alt_msl_m is not None:
        H = np.zeros((1, N_DEFAULT))
        H[0, 3] = H[0, 14] = 1.0
        x, P = kf_update(x, P, np.array([-alt_msl_m - (H @ x)[0]]), H, np.eye(1) * vp.gps_alt_meas_m ** 2, True)
    if vn_m_s is not None and heading_rad is not None:
        ph, th, psi = x[0], x[1], heading_rad
        w = (x[4] + math.sin(th) * x[8] - math.sin(ph) * math.cos(th) * x[9]) / (math.cos(ph) * math.cos(th))

        def ground_velocity(uv):
            cr, sr, cp, sp, cy, sy = np.cos(ph), np.sin(ph), np.cos(th), np.sin(th), np.cos(psi), np.sin(psi)
            Rot = np.array([[cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
                            [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy]])
            return Rot @ np.array([uv[0], uv[1], w])

        uv = x[[8, 9]]
        H = np.zeros((2, N_DEFAULT))
        H[:, [8, 9]] = cjac(ground_velocity, uv)
        y = np.array([vn_m_s, ve_m_s]) - ground_velocity(uv).real
        x, P = kf_update(x, P, y, H, np.eye(2) * prm.gps_vel_meas_m_s ** 2, True)
    return x, P
