"""The estimator's EKF: one framework (validation, initialisation, altimeter hand-over, counters,
health) and two models (``seed``, ``default``; see ``models.py``). Pure: no I/O, no clock; time
is the ``t_us`` of the samples.

Speed: one IMU step must cost a few microseconds in CPython, so the kernels are written with
scalar float math on the sparsity of F and H instead of generic matrices:

- seed: the attitude rows (roll, pitch, yaw rate) and the vertical rows (z, vz) never couple
  (F, H, Q and the initial P are block diagonal), and inside the attitude block F is the
  identity and each H row touches one state, so the attitude covariance stays diagonal and the
  joint 2-D accelerometer update separates exactly into two scalar ones. The kernel is
  therefore three scalar filters and a 2x2 one; it equals the textbook 5x5 EKF (the tests and
  the benchmark check it against numpy and filterpy).
- default: blocks ``[roll, pitch, gyro_bias_x, gyro_bias_y, body_vel_x, body_vel_y,
  accel_bias_x, accel_bias_y]`` (8x8, coupled by the Euler kinematics, the drag dynamics and
  the accelerometer model), ``[yaw_rate]`` and ``[z, vz, accel_bias_z]`` (3x3). Roll and pitch
  enter the vertical block as known inputs (the rotation of the specific force); their
  uncertainty is mapped into the vertical process noise instead of a cross-covariance. The
  accelerometer model is linear, so its two axes are fused as sequential scalar updates, exactly
  equal to the joint 2-D update. The Joseph form ``(I-KH) P (I-KH)^T + K R K^T`` is evaluated in
  its expanded, exactly equal form ``P - K h^T - h K^T + s K K^T`` (``h = P H^T``) on the upper
  triangle. The 8x8 block's F P F^T lines are generated from F's sparsity (kernelgen.py; a test
  regenerates them and diffs).

Use::

    ekf = make_ekf("default")
    flags = ekf.altimeter(t_us, z_ned_m, reset_counter)   # queued, fused once at the next IMU step
    flags = ekf.imu(t_us, ax, ay, az, gx, gy, gz, accel_dt_s, gyro_dt_s, accel_clip, gyro_clip)
    ekf.state(), ekf.covariance(), ekf.innovations(), ekf.health()
"""

from __future__ import annotations

from math import atan2, cos, sin, sqrt

from services.estimator.horizontal import HorizontalFilter
from services.estimator.models import (
    ACCEL_GATED,
    ACCEL_SKIPPED,
    ALT_FUSED,
    ALT_GATED,
    ALT_RESET,
    DEFAULT_STATES,
    DIVERGED,
    DT_INVALID,
    FORCED,
    GAP,
    GYRO_CLIPPED,
    INITIALISED_NOW,
    NOT_INITIALISED,
    OK,
    REJECT_NON_FINITE,
    REJECT_ORDER,
    REJECT_RANGE,
    SEED_STATES,
    YAW_GATED,
    EkfParams,
    default_params,
    horizontal_params,
    vertical_params,
)
from services.estimator.vertical import VerticalFilter

_NEVER = -(1 << 62)
_SPANS = 1 << 30  # internal: the sample's dt spans an IMU gap
_NAN = float("nan")
_INF = float("inf")


class EkfBase:
    """The framework shared by both models. Subclasses provide ``_initialise``, ``_step``,
    ``_alt_update``, ``_on_gap``, ``state``, ``covariance_blocks``."""

    model = ""
    state_names: tuple[str, ...] = ()
    horizontal: HorizontalFilter | None = None  # the horizontal channel (horizontal.py), default model

    def __init__(self, params: EkfParams | None = None) -> None:
        self.params = p = params or default_params(self.model)
        self._max_dt = p.max_dt_s
        self._gap_us = p.max_dt_s * 1e6
        self._amax2 = p.max_accel_m_s2 ** 2
        self._wmax2 = p.max_gyro_rad_s ** 2
        self._n_init = int(p.init_samples)
        self._max_gap_s = p.max_gap_s
        self._clock_us = p.clock_reset_s * 1e6
        self._back_t: int | None = None  # first sample of a suspected clock restart
        self._aclip2 = (0.98 * p.accel_range_m_s2) ** 2 if p.accel_range_m_s2 > 0 else _INF
        self.initialised = False
        self._t_last = _NEVER  # last in-order IMU sample
        self._t_state = _NEVER  # t_us of the current estimate
        self._init_buf: list[tuple[float, ...]] = []
        # altimeter: one pending sample, consumed (fused once) at the next propagated IMU step
        self._alt: tuple[int, float, int] | None = None
        self._t_alt_last = _NEVER
        self._reset_last: int | None = None
        self.last_flags = OK
        # counters (only rare events are counted in the hot path; the rest is derived)
        self.imu_steps = 0
        self.rejected_imu = {"non_finite": 0, "out_of_range": 0, "out_of_order": 0, "dt_invalid": 0}
        self.rejected_alt = {"non_finite": 0, "out_of_range": 0, "out_of_order": 0, "overwritten": 0,
                             "ahead_of_imu": 0}
        self.imu_gaps = 0
        self.imu_short_gaps = 0  # samples lost within max_dt_s: bridged at the next sample's rates
        self.gap_reinits = 0
        self.clock_resets = 0
        self.accel_skipped = 0
        self.accel_gated = 0
        self.yaw_gated = 0
        self.gyro_clipped = 0
        self.alt_updates = 0
        self.alt_gated = 0
        self.alt_resets = 0
        self.forced = {"accel": 0, "yaw": 0, "alt": 0}
        self.diverged = 0
        self.initialisations = 0
        # latest innovations and normalised innovation squared, one tuple (one allocation per
        # step): accel_x, accel_y, gyro_z innovations, accel NIS (2 dof), gyro_z NIS
        self._io = (_NAN,) * 5
        self.inn_alt = _NAN
        self.nis_alt = _NAN

    # --- inputs ------------------------------------------------------------------------------

    def imu(self, t_us: int, ax: float, ay: float, az: float, gx: float, gy: float, gz: float,
            accel_dt: float, gyro_dt: float, accel_clip: int = 0, gyro_clip: int = 0) -> int:
        """One IMU sample (body FRD specific force m/s^2, body rates rad/s, dt s). Returns flags."""
        s = ax + ay + az + gx + gy + gz + accel_dt + gyro_dt
        if s - s != 0.0:  # NaN or inf anywhere
            self.rejected_imu["non_finite"] += 1
            self.last_flags = REJECT_NON_FINITE
            return REJECT_NON_FINITE
        a2 = ax * ax + ay * ay + az * az
        if a2 > self._amax2 or gx * gx + gy * gy + gz * gz > self._wmax2:
            self.rejected_imu["out_of_range"] += 1
            self.last_flags = REJECT_RANGE
            return REJECT_RANGE
        tl = self._t_last
        if t_us <= tl:
            if t_us >= tl - self._clock_us or not self._clock_restarted(t_us):
                self.rejected_imu["out_of_order"] += 1
                self.last_flags = REJECT_ORDER
                return REJECT_ORDER
            tl = _NEVER  # PX4 rebooted: this is the first sample on the new clock
        self._t_last = t_us
        if t_us - tl > self._gap_us and tl != _NEVER:
            # samples were lost: handled before the dt check, as the sample after the gap may carry
            # the gap as its dt (the bridge's dt is the time since the previous HIGHRES_IMU)
            flags = self._gap(t_us - tl, accel_dt, gyro_dt)
            if flags & DT_INVALID:
                return flags
            if flags & _SPANS:  # its dt is the gap, already accounted: measurement update only
                flags = GAP
                accel_dt = gyro_dt = 0.0
        else:
            md = self._max_dt
            if not (0.0 < accel_dt <= md and 0.0 < gyro_dt <= md):
                self.rejected_imu["dt_invalid"] += 1
                self.last_flags = DT_INVALID
                return DT_INVALID
            span = (t_us - tl) * 1e-6
            if span > 1.5 * gyro_dt and tl != _NEVER:
                # samples lost since the filter's previous one, after the bridge (whose dt is the
                # time since ITS previous sample): the missing time is propagated at this sample's
                # rates, not dropped (the rotation over it would be lost for good)
                self.imu_short_gaps += 1
                accel_dt = gyro_dt = span
            flags = OK
        if a2 > self._aclip2:
            accel_clip |= 8  # at the IMU's range: treated as clipped
        if not self.initialised:
            flags |= self._init_step(t_us, ax, ay, az, gx, gy, gz)
            self.last_flags = flags
            return flags
        flags |= self._step(t_us, ax, ay, az, gx, gy, gz, accel_dt, gyro_dt, accel_clip, gyro_clip, a2)
        self.imu_steps += 1
        self._t_state = t_us
        if self._alt is not None and not flags & DIVERGED:
            alt = self._alt
            self._alt = None
            rc = alt[2]
            reset = self._reset_last is not None and rc != self._reset_last
            self._reset_last = rc
            if reset:
                self.alt_resets += 1
            flags |= self._alt_update(t_us, alt[0], alt[1], reset)
        self.last_flags = flags
        return flags

    def altimeter(self, t_us: int, z_ned_m: float, reset_counter: int = 0) -> int:
        """Queue one altimeter sample (NED z, m); it is fused once, at the next IMU step."""
        if z_ned_m - z_ned_m != 0.0:
            self.rejected_alt["non_finite"] += 1
            return REJECT_NON_FINITE
        if abs(z_ned_m) > self.params.max_abs_alt_m:
            self.rejected_alt["out_of_range"] += 1
            return REJECT_RANGE
        if t_us <= self._t_alt_last:
            self.rejected_alt["out_of_order"] += 1
            return REJECT_ORDER
        tl = self._t_last
        if t_us > tl + self._clock_us and tl != _NEVER:
            # far ahead of the IMU's clock: from before a PX4 reboot the IMU stream has already seen
            # (accepting it would reject every sample on the new clock), or bogus
            self.rejected_alt["ahead_of_imu"] += 1
            return REJECT_ORDER
        self._t_alt_last = t_us
        if self._alt is not None:
            self.rejected_alt["overwritten"] += 1
        self._alt = (t_us, float(z_ned_m), int(reset_counter))
        return OK

    # --- clock restarts and gaps --------------------------------------------------------------

    def _clock_restarted(self, t_us: int) -> bool:
        """``t_us`` is more than clock_reset_s behind the last sample. A PX4 reboot restarts its
        boot clock; confirmed by a second such sample after this one (a single stale or corrupt
        sample is only rejected), it resets the filter onto the new clock."""
        b = self._back_t
        if b is None or not b < t_us <= b + self._clock_us:
            self._back_t = t_us
            return False
        self.clock_resets += 1
        self.reinitialise()
        self._back_t = None
        self._t_last = self._t_state = self._t_alt_last = _NEVER
        self._alt = None  # queued on the old clock
        self._reset_last = None  # PX4's reset counters restart too
        return True

    def _gap(self, gap_us: int, accel_dt: float, gyro_dt: float) -> int:
        """IMU samples were lost (more than max_dt_s since the previous one): flag, count, grow the
        covariance over the missing time (re-initialise when longer than max_gap_s). Returns GAP,
        plus _SPANS when the sample's own dt spans the gap (not propagated; the gap growth covers
        it), or DT_INVALID when its dt is invalid otherwise."""
        self.imu_gaps += 1
        md = self._max_dt
        valid = 0.0 < accel_dt <= md and 0.0 < gyro_dt <= md
        gap_s = gap_us * 1e-6
        if self.initialised:
            if gap_s > self._max_gap_s:
                self.gap_reinits += 1
                self.reinitialise()
            else:
                self._on_gap(gap_s - gyro_dt if valid else gap_s)
        if valid:
            return GAP
        if accel_dt > md and gyro_dt > md:
            return GAP | _SPANS
        self.rejected_imu["dt_invalid"] += 1
        self.last_flags = GAP | DT_INVALID
        return GAP | DT_INVALID

    # --- initialisation ----------------------------------------------------------------------

    def _init_step(self, t_us: int, ax: float, ay: float, az: float, gx: float, gy: float, gz: float) -> int:
        buf = self._init_buf
        buf.append((ax, ay, az, gx, gy, gz))
        if len(buf) > self._n_init:
            del buf[0]
        if len(buf) < self._n_init or self._alt is None:
            return NOT_INITIALISED
        n = len(buf)
        mx = sum(b[0] for b in buf) / n
        my = sum(b[1] for b in buf) / n
        mz = sum(b[2] for b in buf) / n
        mgz = sum(b[5] for b in buf) / n
        roll = atan2(-my, -mz)
        pitch = atan2(mx, sqrt(my * my + mz * mz))
        alt = self._alt
        self._alt = None
        self._reset_last = alt[2]
        self._initialise(roll, pitch, mgz, alt[1], (t_us - alt[0]) * 1e-6)
        buf.clear()
        self.initialised = True
        self.initialisations += 1
        self._t_state = t_us
        return INITIALISED_NOW

    def reinitialise(self) -> None:
        """Forget the estimate; the next samples initialise again."""
        self.initialised = False
        self._init_buf.clear()

    def set_state(self, x: list[float], P: list[list[float]] | list[float], t_us: int = 0) -> None:
        """Load a state and covariance (n x n, nested or row-major) and mark initialised (tests,
        replays). Entries outside the model's covariance blocks must be zero."""
        n = len(self.state_names)
        if len(x) != n:
            raise ValueError(f"{self.model}: state needs {n} values, got {len(x)}")
        flat = [float(v) for row in P for v in row] if P and isinstance(P[0], list | tuple) else [float(v) for v in P]
        if len(flat) != n * n:
            raise ValueError(f"{self.model}: covariance needs {n}x{n} values")
        blocks = []
        covered = set()
        for idx, _ in self.covariance_blocks():
            vals = []
            for a in range(len(idx)):
                for b in range(a, len(idx)):
                    vals.append(flat[idx[a] * n + idx[b]])
                    covered.add((idx[a], idx[b]))
                    covered.add((idx[b], idx[a]))
            blocks.append(tuple(vals))
        for i in range(n):
            for j in range(n):
                if (i, j) not in covered and flat[i * n + j] != 0.0:
                    raise ValueError(f"{self.model}: P[{i}][{j}] couples uncorrelated blocks; must be 0")
        self._load(tuple(float(v) for v in x), blocks)
        self.initialised = True
        self._t_state = t_us
        self._t_last = max(self._t_last, t_us)

    def _load(self, x: tuple[float, ...], blocks: list[tuple[float, ...]]) -> None:
        raise NotImplementedError

    def _diverged(self) -> int:
        self.diverged += 1
        self.reinitialise()
        return DIVERGED

    # --- outputs -----------------------------------------------------------------------------

    @property
    def t_us(self) -> int | None:
        return None if self._t_state == _NEVER else self._t_state

    def time_since_alt_s(self) -> float:
        if self._t_alt_last == _NEVER or self._t_state == _NEVER:
            return _INF
        return max(0.0, (self._t_state - self._t_alt_last) * 1e-6)

    def covariance(self) -> list[float]:
        """Row-major n x n covariance."""
        n = len(self.state_names)
        out = [0.0] * (n * n)
        for idx, block in self.covariance_blocks():
            m = len(idx)
            k = 0
            for a in range(m):
                for b in range(a, m):
                    i, j = idx[a], idx[b]
                    out[i * n + j] = out[j * n + i] = block[k]
                    k += 1
        return out

    def covariance_matrix(self) -> list[list[float]]:
        n = len(self.state_names)
        flat = self.covariance()
        return [flat[i * n:(i + 1) * n] for i in range(n)]

    def innovations(self) -> dict[str, float]:
        ix, iy, ig = self._io[:3]
        return {"accel_x": ix, "accel_y": iy, "gyro_z": ig, "alt": self.inn_alt}

    def nis(self) -> dict[str, float]:
        return {"accel": self._io[3], "gyro_z": self._io[4], "alt": self.nis_alt}

    def accel_updates(self) -> int:
        return self.imu_steps - self.accel_skipped - self.accel_gated

    def health(self) -> dict[str, object]:
        """Fields of schemas.messages.EstimatorHealth (plus a few extras)."""
        tsa = self.time_since_alt_s()
        if not self.initialised:
            if self._t_alt_last == _NEVER:
                reason = "initialising: waiting for the altimeter"
            else:
                reason = "initialising: collecting IMU samples"
            healthy = False
        elif tsa > self.params.alt_timeout_s:
            reason, healthy = f"no altimeter for {tsa:.2f} s", False
        else:
            reason, healthy = "", True
        return {
            "initialised": self.initialised,
            "healthy": healthy,
            "reason": reason,
            "imu_steps": self.imu_steps,
            "rejected_imu": dict(self.rejected_imu),
            "accel_updates": self.accel_updates(),
            "accel_skipped": self.accel_skipped,
            "gated": {"accel": self.accel_gated, "gyro_z": self.yaw_gated, "alt": self.alt_gated,
                      **{f"{k}_forced": v for k, v in self.forced.items()}},
            "alt_updates": self.alt_updates,
            "alt_resets": self.alt_resets,
            "time_since_alt_s": tsa,
            "imu_gaps": self.imu_gaps,
            "imu_short_gaps": self.imu_short_gaps,
            "gap_reinits": self.gap_reinits,
            "clock_resets": self.clock_resets,
            "rejected_alt": dict(self.rejected_alt),
            "flags": self.last_flags,
            "diverged": self.diverged,
        }

    # --- model interface ---------------------------------------------------------------------

    def _initialise(self, roll: float, pitch: float, yaw_rate: float, z: float, alt_age_s: float) -> None:
        raise NotImplementedError

    def _step(self, t_us: int, ax: float, ay: float, az: float, p: float, q: float, r: float,
              ad: float, gd: float, aclip: int, gclip: int, a2: float) -> int:
        raise NotImplementedError

    def _alt_update(self, t_us: int, t_alt: int, z_meas: float, reset: bool) -> int:
        raise NotImplementedError

    def _on_gap(self, gap_s: float) -> None:
        pass

    # inputs only the default model uses (the seed model ignores them)
    def thrust(self, t_us: int, thrust: float) -> None:
        pass

    def heading(self, yaw_rad: float) -> None:
        pass

    def vehicle_state(self, armed: bool, on_ground: bool | None) -> None:
        pass

    def gps(self, t_us: int, alt_msl_m: float, vn_m_s: float, ve_m_s: float) -> int:
        return OK

    def state(self) -> list[float]:
        raise NotImplementedError

    def covariance_blocks(self) -> list[tuple[tuple[int, ...], tuple[float, ...]]]:
        """[(state indices, upper triangle of that block row-major)], blocks mutually uncorrelated."""
        raise NotImplementedError


class SeedEkf(EkfBase):
    """The original design's EKF (the ``seed`` model of services/estimator/README.md)."""

    model = "seed"
    state_names = SEED_STATES

    def __init__(self, params: EkfParams | None = None) -> None:
        super().__init__(params)
        p = self.params
        self._k = (p.gravity_m_s2, p.gyro_noise_rad_s_rt_hz ** 2, p.yaw_rate_rw_rad_s2_rt_hz ** 2,
                   p.accel_noise_m_s2_rt_hz ** 2, p.z_noise_m_rt_hz ** 2, p.accel_meas_m_s2 ** 2,
                   p.gyro_z_meas_rad_s ** 2)
        self._ralt = p.alt_meas_m ** 2
        # state and covariance in one tuple (one allocation per step, little GC pressure):
        # roll, pitch, yaw rate, z, vz, then P_roll, P_pitch, P_yawrate, P_zz, P_zvz, P_vzvz
        self._s = (0.0,) * 11

    def _initialise(self, roll, pitch, yaw_rate, z, alt_age_s):
        p = self.params
        sa = p.init_att_sigma_rad ** 2
        self._s = (roll, pitch, yaw_rate, z, 0.0,
                   sa, sa, p.init_yaw_rate_sigma_rad_s ** 2, p.alt_meas_m ** 2, 0.0, p.init_vz_sigma_m_s ** 2)

    def _step(self, t_us, ax, ay, az, p, q, r, ad, gd, aclip, gclip, a2):
        ph, th, yr, z, vz, Pp, Pt, Pr, V00, V01, V11 = self._s
        g, qg, qr, qa, qz, racc, rr = self._k
        # prediction (1)-(5), vz from accel z + g as in the report's code; gyro dt for the
        # attitude rows, accel dt for the vertical rows
        ph += p * gd
        th += q * gd
        z += vz * ad
        vz += (az + g) * ad
        # P- = F P F^T + Q, F = I except F[z, vz] = accel dt
        qgd = qg * gd
        Pp += qgd
        Pt += qgd
        Pr += qr * gd
        V00 += ad * (V01 + V01 + ad * V11) + qz * ad
        V01 += ad * V11
        V11 += qa * ad
        # accelerometer update (6)-(7): h = [g sin(theta), -g sin(phi)], evaluated at x-
        hx = g * cos(th)  # d(a_x)/d(theta)
        hy = -g * cos(ph)  # d(a_y)/d(phi)
        y1 = ax - g * sin(th)
        y2 = ay + g * sin(ph)
        s1 = hx * hx * Pt + racc
        s2 = hy * hy * Pp + racc
        kt = Pt * hx / s1
        kp = Pp * hy / s2
        th += kt * y1
        ph += kp * y2
        Pt *= 1.0 - kt * hx  # P = (I - K H) P
        Pp *= 1.0 - kp * hy
        # yaw-rate update, H = [0 0 1 0 0]
        sr = Pr + rr
        kr = Pr / sr
        yg = r - yr
        yr += kr * yg
        Pr *= 1.0 - kr
        chk = ph + th + yr + z + vz + Pp + Pt + Pr + V00 + V11
        if chk - chk != 0.0:
            return self._diverged()
        self._s = (ph, th, yr, z, vz, Pp, Pt, Pr, V00, V01, V11)
        self._io = (y1, y2, yg, y1 * y1 / s1 + y2 * y2 / s2, yg * yg / sr)
        return OK

    def _on_gap(self, gap_s):
        # samples were lost: the seed's prediction (F, Q = density^2 dt) over the missing time
        if gap_s <= 0.0:
            return
        ph, th, yr, z, vz, Pp, Pt, Pr, V00, V01, V11 = self._s
        _g, qg, qr, qa, qz = self._k[:5]
        T = gap_s
        self._s = (ph, th, yr, z + vz * T, vz, Pp + qg * T, Pt + qg * T, Pr + qr * T,
                   V00 + T * (V01 + V01 + T * V11) + qz * T, V01 + T * V11, V11 + qa * T)

    def _alt_update(self, t_us, t_alt, z_meas, reset):
        # the seed ignores the reset counter (only counted): z_meas = z, H = [0 0 0 1 0]
        ph, th, yr, z, vz, Pp, Pt, Pr, V00, V01, V11 = self._s
        s = V00 + self._ralt
        k0 = V00 / s
        k1 = V01 / s
        y = z_meas - z
        z += k0 * y
        vz += k1 * y
        # P = (I - K H) P
        V11 -= k1 * V01
        V00 *= 1.0 - k0
        V01 *= 1.0 - k0
        if (z + vz + V00 + V11) - (z + vz + V00 + V11) != 0.0:
            return self._diverged()
        self._s = (ph, th, yr, z, vz, Pp, Pt, Pr, V00, V01, V11)
        self.inn_alt = y
        self.nis_alt = y * y / s
        self.alt_updates += 1
        return ALT_FUSED | (ALT_RESET if reset else 0)

    def state(self):
        return list(self._s[:5])

    def _load(self, x, blocks):
        self._s = (*x, blocks[0][0], blocks[1][0], blocks[2][0], *blocks[3])

    def covariance_blocks(self):
        Pp, Pt, Pr, V00, V01, V11 = self._s[5:]
        return [((0,), (Pp,)), ((1,), (Pt,)), ((2,), (Pr,)), ((3, 4), (V00, V01, V11))]


class DefaultEkf(EkfBase):
    """The seed with its known weaknesses fixed (see models.py)."""

    model = "default"
    state_names = DEFAULT_STATES

    def __init__(self, params: EkfParams | None = None) -> None:
        super().__init__(params)
        p = self.params
        self._k = (
            p.gravity_m_s2, p.gyro_noise_rad_s_rt_hz ** 2, p.yaw_rate_rw_rad_s2_rt_hz ** 2,
            p.gyro_noise_y_rad_s_rt_hz ** 2, p.accel_meas_y_m_s2 ** 2, p.accel_bias_rw_m_s3_rt_hz ** 2,
            p.gyro_bias_rw_rad_s2_rt_hz ** 2, p.attitude_consider_tau_s, 0.0,
            p.accel_meas_m_s2 ** 2, p.gyro_z_meas_rad_s ** 2, 1.0 / p.accel_norm_deweight_m_s2 ** 2,
            p.accel_norm_skip_m_s2, p.gate_chi2_1dof, p.drag_coeff_1_s, p.body_vel_noise_m_s2_rt_hz ** 2,
        )
        self.vparams = vertical_params(p)
        self.vert = VerticalFilter(self.vparams)
        self.horizontal = HorizontalFilter(horizontal_params(p)) if p.horizontal else None
        self._to_acc_us = p.gate_timeout_accel_s * 1e6
        self._to_yaw_us = p.gate_timeout_yaw_s * 1e6
        self._lat_max = p.alt_max_latency_s if p.alt_latency_comp else 0.0
        self._gap_q = (p.gap_rate_sigma_rad_s ** 2, p.gap_accel_sigma_m_s2 ** 2)
        self._rgps_v = p.gps_vel_meas_m_s ** 2
        # attitude state and covariance in one tuple (one allocation per step, little GC pressure):
        #   [0:9]   roll, pitch, yaw rate, gyro bias x, gyro bias y, body vel x, body vel y,
        #           accel bias x, accel bias y
        #   [9:45]  attitude block [roll, pitch, gyro bias x, gyro bias y, body vel x, body vel y,
        #           accel bias x, accel bias y], upper triangle row-major
        #   [45]    yaw-rate variance
        # the vertical channel is its own filter (vertical.py)
        self._s = (0.0,) * 46
        self._gate_t0_ax: int | None = None
        self._gate_t0_ay: int | None = None
        self._gate_t0_yaw: int | None = None
        self.heading_rad: float | None = None  # PX4's heading (for GPS velocity), an input
        self._ever_armed = False
        self.gps_vel_updates = 0
        self.gps_vel_gated = 0
        self.inn_gps_vel = (_NAN, _NAN)

    # --- extra inputs of the default model ------------------------------------------------

    def thrust(self, t_us: int, thrust: float) -> None:
        """A collective thrust command (0..1) in effect from PX4 time ``t_us`` (the thrust model)."""
        self.vert.add_thrust(t_us, thrust)

    def heading(self, yaw_rad: float) -> None:
        """PX4's heading (EKF2's yaw), taken only while held on the take-off ground: in flight PX4
        SIH's EKF2 yaw wanders by up to ~25 deg, so the heading is then integrated from the body
        rates (yaw-rate noise ~0.001 rad/sqrt(s): < 1 deg a minute)."""
        if yaw_rad - yaw_rad == 0.0 and (self.vert.ground_lock or self.heading_rad is None):
            self.heading_rad = yaw_rad

    def vehicle_state(self, armed: bool, on_ground: bool | None) -> None:
        """What PX4 says. Disarmed on the ground before the first arming: held on the take-off
        ground (z = 0), until the take-off (PX4 says airborne, or the commanded thrust lifts: the
        vertical filter checks that on every step); disarmed on the ground: at rest (vz = 0).
        ``on_ground`` None: PX4 does not say. A filter that first hears of the vehicle armed or in
        the air (started in flight) is never held."""
        v = self.vert
        v.at_rest = (not armed) and on_ground is True
        v.armed = armed
        if armed:
            self._ever_armed = True
        if not armed and on_ground is True and not self._ever_armed and not v.ground_lock:
            v.ground_lock = True
            if self.initialised:
                # initialised before PX4 said so: the height is 0 here, what the filter had taken
                # for height is the altimeter's (and the GPS') offset
                x = v.x
                x[4] += x[0]
                x[5] += x[0]
                x[0] = 0.0
        if v.ground_lock and armed and on_ground is False:
            v.ground_lock = False

    def gps(self, t_us: int, alt_msl_m: float, vn_m_s: float, ve_m_s: float) -> int:
        """One GPS fix: altitude (AMSL, m) to the vertical channel, north/east velocity (m/s, NaN:
        unknown) to the body velocity of the attitude block (rotated by :meth:`heading`)."""
        if not self.initialised:
            return NOT_INITIALISED
        out = OK
        if alt_msl_m - alt_msl_m == 0.0 and self.vert.gps_altitude(alt_msl_m, 0.0):
            out |= ALT_FUSED
        if self.heading_rad is not None and (vn_m_s + ve_m_s) - (vn_m_s + ve_m_s) == 0.0:
            self._gps_velocity(vn_m_s, ve_m_s)
        return out

    def _gps_velocity(self, vn: float, ve: float) -> None:
        s = list(self._s)
        ph, th = s[0], s[1]
        u, v = s[5], s[6]
        psi = self.heading_rad
        sph, cph, sth, cth, sps, cps = sin(ph), cos(ph), sin(th), cos(th), sin(psi), cos(psi)
        w = (self.vert.x[1] + sth * u - sph * cth * v) / (cph * cth)
        # ground velocity = R(roll, pitch, yaw) (u, v, w) (no wind); H on u, v
        r00, r01, r02 = cth * cps, sph * sth * cps - cph * sps, cph * sth * cps + sph * sps
        r10, r11, r12 = cth * sps, sph * sth * sps + cph * cps, cph * sth * sps - sph * cps
        gate = self.params.gate_chi2_1dof
        inn = []
        for meas, h4, h5, hw in ((vn, r00, r01, r02), (ve, r10, r11, r12)):
            y = meas - (h4 * s[5] + h5 * s[6] + hw * w)
            if not _upd8(s, 9, {4: h4, 5: h5}, y, self._rgps_v, gate):
                self.gps_vel_gated += 1
            inn.append(y)
        self.inn_gps_vel = (inn[0], inn[1])
        self.gps_vel_updates += 1
        self._s = tuple(s)

    def _initialise(self, roll, pitch, yaw_rate, z, alt_age_s):
        p = self.params
        g = p.gravity_m_s2
        sa = p.init_att_sigma_rad ** 2
        sb = p.init_gyro_bias_sigma_rad_s ** 2
        su = p.init_body_vel_sigma_m_s ** 2
        sab = p.init_accel_bias_xy_sigma_m_s2 ** 2
        A = [0.0] * 36
        # roll/pitch come from the mean specific force, which holds the accel x/y bias:
        # roll error = -b_y / g, pitch error = +b_x / g (correlated with the bias states' errors)
        A[_UP[0, 0]] = A[_UP[1, 1]] = sa + sab / (g * g)
        A[_UP[2, 2]] = A[_UP[3, 3]] = sb
        A[_UP[4, 4]] = A[_UP[5, 5]] = su
        A[_UP[6, 6]] = A[_UP[7, 7]] = sab
        A[_UP[0, 7]] = sab / g
        A[_UP[1, 6]] = -sab / g
        self._s = (roll, pitch, yaw_rate) + (0.0,) * 6 + tuple(A) + (p.init_yaw_rate_sigma_rad_s ** 2,)
        self._gate_t0_ax = self._gate_t0_ay = self._gate_t0_yaw = None
        # the vertical channel: on the take-off ground (height 0, the altimeter's reading its
        # offset) unless PX4 says the vehicle flies; then the altimeter's origin is the ground
        v = self.vert
        lock, rest = v.ground_lock, v.at_rest
        v.reset(0.0 if lock else z)
        v.ground_lock, v.at_rest = lock, rest
        v.altimeter(0, z, 0.0)

    def _on_gap(self, gap_s):
        # samples were lost: predict over the missing time without them. z moves with vz, the rest
        # holds; the covariance grows by the noise densities over the gap plus the motion the lost
        # samples would have shown (unknown body rates / accelerations held over the gap)
        if gap_s <= 0.0:
            return
        _g, qg, qr, qgy, _ra_y, qba, qbg = self._k[:7]
        quv = self._k[15]
        qw, qacc = self._gap_q
        T = gap_s
        s = list(self._s)
        for i, q in ((0, qg + qw * T), (1, qgy + qw * T), (2, qbg), (3, qbg), (4, quv + qacc * T),
                     (5, quv + qacc * T), (6, qba), (7, qba)):
            s[9 + _UP[i, i]] += q * T
        s[45] += qr * T
        self._s = tuple(s)
        self.vert.coast(gap_s)

    def _step(self, t_us, ax, ay, az, p, q, r, ad, gd, aclip, gclip, a2):
        (ph, th, yr, bx, by, u, v, bax, bay,
         A00, A01, A02, A03, A04, A05, A06, A07, A11, A12, A13, A14, A15, A16, A17, A22, A23, A24,
         A25, A26, A27, A33, A34, A35, A36, A37, A44, A45, A46, A47, A55, A56, A57, A66, A67, A77,
         Prr) = self._s
        g, qg, qr, qgy, racc_y, qba, qbg, tauc, _unused, racc, rr, dw2, skip, gate1, c, quv = self._k
        vert = self.vert
        vz = vert.x[1]
        flags = 0

        # --- attitude block prediction ---
        # Euler kinematics with bias-corrected rates; body velocity (air-relative, FRD):
        #   du/dt = -g sin(th) - c u - (q w - r v),  dv/dt = g sin(ph) cos(th) - c v - (r u - p w)
        # with the body z velocity w from vz, roll, pitch (an input here); biases: random walks
        pc = p - bx
        qc = q - by
        sph = sin(ph)
        cph = cos(ph)
        sth = sin(th)
        cth = cos(th)
        tth = sth / cth
        e1 = qc * sph + r * cph
        e2 = qc * cph - r * sph
        if self.heading_rad is not None:
            self.heading_rad += e1 / cth * gd
        wb = (vz + sth * u - sph * cth * v) / (cph * cth)
        gcth = g * cth
        ph_n = ph + (pc + e1 * tth) * gd
        th_n = th + e2 * gd
        u_n = u + (-g * sth - c * u - qc * wb + r * v) * gd
        v = v + (gcth * sph - c * v - r * u + pc * wb) * gd
        ph = ph_n
        th = th_n
        u = u_n
        # F rows (rows 2, 3, 6, 7 are identity):
        #   0: [f00 f01 -gd f03 0 0 0 0]   1: [f10 1 0 f13 0 0 0 0]
        #   4: [0 g41 0 g43 g44 g45 0 0]   5: [g50 g51 g52 0 g54 g55 0 0]
        f00 = 1.0 + gd * e2 * tth
        f01 = gd * e1 / (cth * cth)
        f03 = -gd * sph * tth
        f10 = -gd * e1
        f13 = -gd * cph
        g41 = -gcth * gd
        g43 = wb * gd
        g44 = 1.0 - c * gd
        g45 = r * gd
        g50 = gcth * cph * gd
        g51 = -g * sph * sth * gd
        g52 = -g43
        g54 = -g45
        g55 = g44
        # --- begin generated by services/estimator/kernelgen.py: P = F P F^T (do not edit) ---
        R00 = f00 * A00 + f01 * A01 - gd * A02 + f03 * A03
        R01 = f00 * A01 + f01 * A11 - gd * A12 + f03 * A13
        R02 = f00 * A02 + f01 * A12 - gd * A22 + f03 * A23
        R03 = f00 * A03 + f01 * A13 - gd * A23 + f03 * A33
        R04 = f00 * A04 + f01 * A14 - gd * A24 + f03 * A34
        R05 = f00 * A05 + f01 * A15 - gd * A25 + f03 * A35
        R06 = f00 * A06 + f01 * A16 - gd * A26 + f03 * A36
        R07 = f00 * A07 + f01 * A17 - gd * A27 + f03 * A37
        R10 = f10 * A00 + A01 + f13 * A03
        R11 = f10 * A01 + A11 + f13 * A13
        R12 = f10 * A02 + A12 + f13 * A23
        R13 = f10 * A03 + A13 + f13 * A33
        R14 = f10 * A04 + A14 + f13 * A34
        R15 = f10 * A05 + A15 + f13 * A35
        R16 = f10 * A06 + A16 + f13 * A36
        R17 = f10 * A07 + A17 + f13 * A37
        R40 = g41 * A01 + g43 * A03 + g44 * A04 + g45 * A05
        R41 = g41 * A11 + g43 * A13 + g44 * A14 + g45 * A15
        R42 = g41 * A12 + g43 * A23 + g44 * A24 + g45 * A25
        R43 = g41 * A13 + g43 * A33 + g44 * A34 + g45 * A35
        R44 = g41 * A14 + g43 * A34 + g44 * A44 + g45 * A45
        R45 = g41 * A15 + g43 * A35 + g44 * A45 + g45 * A55
        R46 = g41 * A16 + g43 * A36 + g44 * A46 + g45 * A56
        R47 = g41 * A17 + g43 * A37 + g44 * A47 + g45 * A57
        R50 = g50 * A00 + g51 * A01 + g52 * A02 + g54 * A04 + g55 * A05
        R51 = g50 * A01 + g51 * A11 + g52 * A12 + g54 * A14 + g55 * A15
        R52 = g50 * A02 + g51 * A12 + g52 * A22 + g54 * A24 + g55 * A25
        R53 = g50 * A03 + g51 * A13 + g52 * A23 + g54 * A34 + g55 * A35
        R54 = g50 * A04 + g51 * A14 + g52 * A24 + g54 * A44 + g55 * A45
        R55 = g50 * A05 + g51 * A15 + g52 * A25 + g54 * A45 + g55 * A55
        R56 = g50 * A06 + g51 * A16 + g52 * A26 + g54 * A46 + g55 * A56
        R57 = g50 * A07 + g51 * A17 + g52 * A27 + g54 * A47 + g55 * A57
        A00 = f00 * R00 + f01 * R01 - gd * R02 + f03 * R03
        A01 = f10 * R00 + R01 + f13 * R03
        A02 = R02
        A03 = R03
        A04 = g41 * R01 + g43 * R03 + g44 * R04 + g45 * R05
        A05 = g50 * R00 + g51 * R01 + g52 * R02 + g54 * R04 + g55 * R05
        A06 = R06
        A07 = R07
        A11 = f10 * R10 + R11 + f13 * R13
        A12 = R12
        A13 = R13
        A14 = g41 * R11 + g43 * R13 + g44 * R14 + g45 * R15
        A15 = g50 * R10 + g51 * R11 + g52 * R12 + g54 * R14 + g55 * R15
        A16 = R16
        A17 = R17
        A24 = R42
        A25 = R52
        A34 = R43
        A35 = R53
        A44 = g41 * R41 + g43 * R43 + g44 * R44 + g45 * R45
        A45 = g50 * R40 + g51 * R41 + g52 * R42 + g54 * R44 + g55 * R45
        A46 = R46
        A47 = R47
        A55 = g50 * R50 + g51 * R51 + g52 * R52 + g54 * R54 + g55 * R55
        A56 = R56
        A57 = R57
        # --- end generated ---
        A00 += qg * gd
        A11 += qgy * gd
        qbd = qbg * gd
        A22 += qbd
        A33 += qbd
        qud = quv * gd
        A44 += qud
        A55 += qud
        qad = qba * ad
        A66 += qad
        A77 += qad
        Prr += qr * gd

        # --- vertical channel: thrust model or specific force rotated by the predicted roll and
        # pitch (vertical.py); roll/pitch uncertainty enters as vertical-acceleration noise ---
        sph = sin(ph)
        cph = cos(ph)
        sth = sin(th)
        cth = cos(th)
        c33 = cph * cth
        fz = az - vert.x[2]
        att_q = 0.0
        if tauc > 0.0:
            jp = cph * cth * ay - sph * cth * fz  # d(aD)/d(roll)
            jt = -cth * ax - sph * sth * ay - cph * sth * fz  # d(aD)/d(pitch)
            att_q = jp * jp * A00 + 2.0 * jp * jt * A01 + jt * jt * A11
        wb = (vz + sth * u - sph * cth * v) / c33
        vert.predict(t_us, ad, ax, ay, az, sph, cph, sth, cth, wb, att_q, bool(aclip))

        # --- accelerometer update: body drag plus bias, f_x = -c u + b_ax, f_y = -c v + b_ay
        # (linear: sequential scalar updates are exactly the joint one), Joseph form, per-axis
        # chi-square gates ---
        dev = sqrt(a2) - g
        y1 = y2 = nis1 = nis2 = _NAN
        if aclip or dev > skip or dev < -skip:
            flags |= ACCEL_SKIPPED
            self.accel_skipped += 1
        else:
            dwf = 1.0 + dev * dev * dw2
            for axis in (0, 1):
                if axis == 0:
                    h0 = A06 - c * A04
                    h1 = A16 - c * A14
                    h2 = A26 - c * A24
                    h3 = A36 - c * A34
                    h4 = A46 - c * A44
                    h5 = A56 - c * A45
                    h6 = A66 - c * A46
                    h7 = A67 - c * A47
                    s = racc * dwf + h6 - c * h4
                    y = ax + c * u - bax
                    y1 = y
                    nis1 = nis = y * y / s
                else:
                    h0 = A07 - c * A05
                    h1 = A17 - c * A15
                    h2 = A27 - c * A25
                    h3 = A37 - c * A35
                    h4 = A47 - c * A45
                    h5 = A57 - c * A55
                    h6 = A67 - c * A56
                    h7 = A77 - c * A57
                    s = racc_y * dwf + h7 - c * h5
                    y = ay + c * v - bay
                    y2 = y
                    nis2 = nis = y * y / s
                if nis > gate1:
                    gf = self._gated_acc(t_us, axis)
                    flags |= gf
                    if gf & FORCED:
                        if axis == 0:
                            A44 += y * y / (c * c)
                        else:
                            A55 += y * y / (c * c)
                    continue
                if axis == 0:
                    if self._gate_t0_ax is not None:
                        self._gate_t0_ax = None
                elif self._gate_t0_ay is not None:
                    self._gate_t0_ay = None
                iss = 1.0 / s
                K0 = h0 * iss
                K1 = h1 * iss
                K2 = h2 * iss
                K3 = h3 * iss
                K4 = h4 * iss
                K5 = h5 * iss
                K6 = h6 * iss
                K7 = h7 * iss
                n0 = h0 - K0 * s
                n1 = h1 - K1 * s
                n2 = h2 - K2 * s
                n3 = h3 - K3 * s
                n4 = h4 - K4 * s
                n5 = h5 - K5 * s
                n6 = h6 - K6 * s
                n7 = h7 - K7 * s
                ph += K0 * y
                th += K1 * y
                bx += K2 * y
                by += K3 * y
                u += K4 * y
                v += K5 * y
                bax += K6 * y
                bay += K7 * y
                A00 -= K0 * h0 + n0 * K0
                A01 -= K0 * h1 + n0 * K1
                A02 -= K0 * h2 + n0 * K2
                A03 -= K0 * h3 + n0 * K3
                A04 -= K0 * h4 + n0 * K4
                A05 -= K0 * h5 + n0 * K5
                A06 -= K0 * h6 + n0 * K6
                A07 -= K0 * h7 + n0 * K7
                A11 -= K1 * h1 + n1 * K1
                A12 -= K1 * h2 + n1 * K2
                A13 -= K1 * h3 + n1 * K3
                A14 -= K1 * h4 + n1 * K4
                A15 -= K1 * h5 + n1 * K5
                A16 -= K1 * h6 + n1 * K6
                A17 -= K1 * h7 + n1 * K7
                A22 -= K2 * h2 + n2 * K2
                A23 -= K2 * h3 + n2 * K3
                A24 -= K2 * h4 + n2 * K4
                A25 -= K2 * h5 + n2 * K5
                A26 -= K2 * h6 + n2 * K6
                A27 -= K2 * h7 + n2 * K7
                A33 -= K3 * h3 + n3 * K3
                A34 -= K3 * h4 + n3 * K4
                A35 -= K3 * h5 + n3 * K5
                A36 -= K3 * h6 + n3 * K6
                A37 -= K3 * h7 + n3 * K7
                A44 -= K4 * h4 + n4 * K4
                A45 -= K4 * h5 + n4 * K5
                A46 -= K4 * h6 + n4 * K6
                A47 -= K4 * h7 + n4 * K7
                A55 -= K5 * h5 + n5 * K5
                A56 -= K5 * h6 + n5 * K6
                A57 -= K5 * h7 + n5 * K7
                A66 -= K6 * h6 + n6 * K6
                A67 -= K6 * h7 + n6 * K7
                A77 -= K7 * h7 + n7 * K7

        # --- yaw-rate update from gyro z ---
        yg = nis_g = _NAN
        if gclip & 4:
            flags |= GYRO_CLIPPED
            self.gyro_clipped += 1
        else:
            sr = Prr + rr
            yg = r - yr
            nis_g = yg * yg / sr
            if nis_g > gate1:
                flags |= YAW_GATED
                self.yaw_gated += 1
                t0g = self._gate_t0_yaw
                if t0g is None:
                    self._gate_t0_yaw = t_us
                elif t_us - t0g > self._to_yaw_us:
                    Prr += yg * yg
                    self._gate_t0_yaw = None
                    self.forced["yaw"] += 1
                    flags |= FORCED
            else:
                if self._gate_t0_yaw is not None:
                    self._gate_t0_yaw = None
                kr = Prr / sr
                yr += kr * yg
                Prr = (1.0 - kr) * (1.0 - kr) * Prr + kr * kr * rr  # Joseph, scalar

        chk = (ph + th + yr + bx + by + u + v + bax + bay + A00 + A11 + A22 + A33 + A44 + A55
               + A66 + A77 + Prr)
        if chk - chk != 0.0 or not vert.finite():
            return self._diverged()
        hz = self.horizontal
        if hz is not None and self.heading_rad is not None:  # x/y beside: this step's attitude, heading
            vx = vert.x
            hz.imu(t_us, ax, ay, az, ph, th, self.heading_rad, vx[2], vx[1], vert.at_rest,
                   vert.ground_lock or vert.at_rest)
        self._s = (ph, th, yr, bx, by, u, v, bax, bay,
                   A00, A01, A02, A03, A04, A05, A06, A07, A11, A12, A13, A14, A15, A16, A17, A22, A23, A24,
                   A25, A26, A27, A33, A34, A35, A36, A37, A44, A45, A46, A47, A55, A56, A57, A66, A67, A77,
                   Prr)
        self._io = (y1, y2, yg, nis1 + nis2 if nis1 <= gate1 and nis2 <= gate1 else _NAN, nis_g)
        return flags

    def _gated_acc(self, t_us, axis):
        """Count a gated accelerometer axis; FORCED when it has been gated too long."""
        self.accel_gated += 1
        attr = "_gate_t0_ax" if axis == 0 else "_gate_t0_ay"
        t0g = getattr(self, attr)
        if t0g is None:
            setattr(self, attr, t_us)
        elif t_us - t0g > self._to_acc_us:
            # gated for too long: the filter, not the sensor, is wrong; widen and re-accept
            setattr(self, attr, None)
            self.forced["accel"] += 1
            return ACCEL_GATED | FORCED
        return ACCEL_GATED

    def _alt_update(self, t_us, t_alt, z_meas, reset):
        v = self.vert
        lat = (t_us - t_alt) * 1e-6 if self._lat_max > 0.0 else 0.0
        lat = 0.0 if lat < 0.0 else self._lat_max if lat > self._lat_max else lat
        if reset:
            # the altimeter's origin moved (PX4 reset its local position): re-reference, no jump
            v.alt_initialised = False
            v.altimeter(t_us, z_meas, lat)
            self.inn_alt = 0.0
            return ALT_RESET
        fused, gated = v.altimeter(t_us, z_meas, lat)
        self.inn_alt = v.inn_alt
        self.nis_alt = v.nis_alt
        if not v.finite():
            return self._diverged()
        if gated:
            self.alt_gated += 1
        if fused:
            self.alt_updates += 1
            if gated:  # gated for long and then re-accepted (the vertical block reopened)
                self.forced["alt"] += 1
                return ALT_FUSED | ALT_GATED | FORCED
            return ALT_FUSED
        return ALT_GATED if gated else ALT_RESET  # not gated, not fused: it re-learnt the offset after a reset

    def state(self):
        s = self._s
        vx = self.vert.x
        return [s[0], s[1], s[2], vx[0], vx[1], vx[2], *s[3:9], vx[3], vx[4], vx[5]]

    def _load(self, x, blocks):
        A, (prr,), V = blocks
        self._s = (x[0], x[1], x[2], *x[6:12], *A, prr)
        self.vert.load([x[3], x[4], x[5], x[12], x[13], x[14]], V)
        self.vert.alt_initialised = self.vert.gps_initialised = True

    def covariance_blocks(self):
        s = self._s
        return [((0, 1, 6, 7, 8, 9, 10, 11), s[9:45]), ((2,), s[45:46]),
                ((3, 4, 5, 12, 13, 14), self.vert.covariance_upper())]

    def health(self):
        h = super().health()
        v = self.vert
        h.update(thrust_model=v.mode == "thrust", gps_updates=v.gps_updates, gps_vel_updates=self.gps_vel_updates,
                 alt_jumps=v.alt_jumps, alt_speed_errors=v.speed_errors, thrust_gain_relearns=v.thrust_gain_relearns,
                 ground_lock=v.ground_lock)
        h["gated"]["gps"] = v.gps_gated
        h["gated"]["gps_vel"] = self.gps_vel_gated
        return h


def _upd8(s: list[float], off: int, H: dict[int, float], y: float, r: float, gate: float) -> bool:
    """Scalar update of the 8-state attitude block held in ``s`` (states at s[0:2] and s[3:9] in
    block order, upper triangle at s[off:off+36]); sparse H over block indices. Joseph form.
    False (nothing changed) when the innovation fails the chi-square gate."""
    idx = (0, 1, 3, 4, 5, 6, 7, 8)  # block index -> position of the state in s
    n = 8
    P = [[s[off + _UP[i, j]] for j in range(n)] for i in range(n)]
    ph = [sum(P[i][j] * h for j, h in H.items()) for i in range(n)]
    sv = sum(ph[j] * h for j, h in H.items()) + r
    if y * y / sv > gate:
        return False
    K = [v / sv for v in ph]
    for i in range(n):
        s[idx[i]] += K[i] * y
    for i in range(n):
        for j in range(i, n):
            s[off + _UP[i, j]] = P[i][j] - K[i] * ph[j] - ph[i] * K[j] + sv * K[i] * K[j]
    return True


# index of (i, j) in the 8x8 attitude block's upper triangle (row-major)
_UP: dict[tuple[int, int], int] = {}
for _i in range(8):
    for _j in range(_i, 8):
        _UP[_i, _j] = _UP[_j, _i] = sum(8 - k for k in range(_i)) + _j - _i
MODEL_CLASSES: dict[str, type[EkfBase]] = {"seed": SeedEkf, "default": DefaultEkf}


def make_ekf(model: str = "default", params: EkfParams | None = None) -> EkfBase:
    if model not in MODEL_CLASSES:
        raise ValueError(f"unknown estimator model {model!r} (one of {', '.join(MODEL_CLASSES)})")
    return MODEL_CLASSES[model](params or default_params(model))


__all__ = ["DefaultEkf", "EkfBase", "SeedEkf", "make_ekf"]
