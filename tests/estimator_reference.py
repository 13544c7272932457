"""Dense reference implementations of the estimator's two models (``services.estimator``),
written from the equations with generic numpy matrices: complex-step Jacobians of the process and
measurement functions, the literal Joseph product ``(I-KH) P (I-KH)^T + K R K^T`` (the seed:
``(I-KH) P``, eq. (12)) and joint 2-D accelerometer updates. Independent of the sparse scalar
kernels in ``services/estimator/ekf.py``; slow; used by the tests and by
``bench/bench_estimator.py`` to check the kernels (so it lives with the tests, not in the service).
They cover the prediction and the updates without gates, noise adaptation, gaps or clipping.
"""

from __future__ import annotations

import math

import numpy as np

from services.estimator.models import EkfParams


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
    P = IKH @ P @ IKH.T + K @ R @ K.T if joseph else IKH @ P  # (12) for the seed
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
    # (6)-(7), H_acc, (8)-(12)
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


def ref_default_step(x, P, imu, prm: EkfParams, alt=None, alt_lat_s=0.0):
    """x = [roll, pitch, r, z, vz, baz, bgx, bgy, u, v, bax, bay]."""
    ax, ay, az, p, q, r, ad, gd = imu
    g, c = prm.gravity_m_s2, prm.drag_coeff_1_s
    ia = [0, 1, 6, 7, 8, 9, 10, 11]
    iv = [3, 4, 5]
    ph0, th0 = x[0], x[1]
    wb = (x[4] + math.sin(th0) * x[8] - math.sin(ph0) * math.cos(th0) * x[9]) / (math.cos(ph0) * math.cos(th0))

    def f_att(xa):
        ph, th, bx, by, u, v, _bax, _bay = xa
        pc, qc = p - bx, q - by
        d = np.array([
            pc + (qc * np.sin(ph) + r * np.cos(ph)) * np.tan(th),
            qc * np.cos(ph) - r * np.sin(ph),
            0.0, 0.0,
            -g * np.sin(th) - c * u - (qc * wb - r * v),
            g * np.sin(ph) * np.cos(th) - c * v - (r * u - pc * wb),
            0.0, 0.0,
        ])
        return xa + gd * d

    xa = np.array([x[i] for i in ia])
    xa_m = f_att(xa).real
    Fa = cjac(f_att, xa)
    ph, th = xa_m[0], xa_m[1]

    def a_down(ph_, th_, ba_):
        return (-np.sin(th_) * ax + np.sin(ph_) * np.cos(th_) * ay + np.cos(ph_) * np.cos(th_) * (az - ba_) + g)

    def f_v(xv):
        z, vz, ba = xv
        return np.array([z + vz * ad, vz + a_down(ph, th, ba) * ad, ba])

    xv = np.array([x[i] for i in iv])
    xv_m = f_v(xv).real
    Fv = cjac(f_v, xv)
    F = np.eye(12)
    for a, i in enumerate(ia):
        for b, j in enumerate(ia):
            F[i, j] = Fa[a, b]
    for a, i in enumerate(iv):
        for b, j in enumerate(iv):
            F[i, j] = Fv[a, b]
    qg = prm.gyro_noise_rad_s_rt_hz ** 2
    qbg = prm.gyro_bias_rw_rad_s2_rt_hz ** 2
    quv = prm.body_vel_noise_m_s2_rt_hz ** 2
    qba = prm.accel_bias_rw_m_s3_rt_hz ** 2
    Q = np.zeros((12, 12))
    for i, qq in zip(ia[:6], (qg, qg, qbg, qbg, quv, quv), strict=True):
        Q[i, i] = qq * gd
    Q[10, 10] = Q[11, 11] = qba * ad
    Q[2, 2] = prm.yaw_rate_rw_rad_s2_rt_hz ** 2 * gd
    Pm = F @ P @ F.T + Q
    # attitude uncertainty of the predicted roll/pitch mapped into the vz noise
    J = cjac(lambda e: np.array([a_down(e[0], e[1], xv[2])]), np.array([ph, th]))
    consider = prm.attitude_consider_tau_s * (J @ Pm[np.ix_([0, 1], [0, 1])] @ J.T).item()
    Pm[3, 3] += prm.z_noise_m_rt_hz ** 2 * ad
    Pm[4, 4] += (prm.accel_noise_m_s2_rt_hz ** 2 + consider) * ad
    Pm[5, 5] += prm.accel_bias_rw_m_s3_rt_hz ** 2 * ad
    xm = np.array(x, dtype=float)
    for a, i in enumerate(ia):
        xm[i] = xa_m[a]
    for a, i in enumerate(iv):
        xm[i] = xv_m[a]
    # accelerometer, joint 2-D: f_xy = -c [u, v] + [b_ax, b_ay]
    dev = math.sqrt(ax * ax + ay * ay + az * az) - g
    re = prm.accel_meas_m_s2 ** 2 * (1.0 + (dev / prm.accel_norm_deweight_m_s2) ** 2)
    H = np.zeros((2, 12))
    H[0, 8] = H[1, 9] = -c
    H[0, 10] = H[1, 11] = 1.0
    x1, P1 = kf_update(xm, Pm, np.array([ax, ay]) - H @ xm, H, np.eye(2) * re, True)
    Hr = np.zeros((1, 12))
    Hr[0, 2] = 1.0
    x2, P2 = kf_update(x1, P1, np.array([r - x1[2]]), Hr, np.eye(1) * prm.gyro_z_meas_rad_s ** 2, True)
    if alt is not None:
        Ha = np.zeros((1, 12))
        Ha[0, 3] = 1.0
        Ha[0, 4] = -alt_lat_s
        x2, P2 = kf_update(x2, P2, np.array([alt - (Ha @ x2)[0]]), Ha, np.eye(1) * prm.alt_meas_m ** 2, True)
    return x2, P2
