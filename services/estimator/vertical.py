"""The default model's vertical channel (pure: no I/O, no clock).

State ``[z, vz, b_az, k_T, b_alt, b_gps]`` (NED, down positive):

- ``z``, ``vz``: height and vertical speed of the vehicle relative to the take-off ground;
- ``b_az``: accelerometer z bias, m/s^2;
- ``k_T``: thrust gain, m/s^2 of specific force per unit of commanded collective thrust (PX4
  SIH: 4 rotors x 5 N on 1 kg = 20);
- ``b_alt``: altimeter offset, m: an altimeter sample (barometric height, or PX4's local z) is
  ``z + b_alt``; learnt on the ground (where ``z = 0``), so the altimeter's own origin and PX4's
  boot-time barometer calibration step do not become height errors;
- ``b_gps``: the GPS altitude's offset: ``-alt_msl = z + b_gps``.

Two process models, chosen on every IMU step:

``accel``
    The accelerometer is the input: ``dvz/dt = (R f)_D + g`` with ``f`` the bias-corrected
    specific force (the classic strapdown vertical channel). Its white noise (PX4 SIH: ~1 m/s^2
    per sample at 250 Hz when armed) integrates into vz and, with a barometer of ~6 cm, limits
    height to ~4 cm RMS.
``thrust``
    The collective thrust the controller commanded drives the vehicle: ``dvz/dt = g - cos(roll)
    cos(pitch) k_T T_lag - c vz`` with ``T_lag`` the command delayed (``thrust_delay_s``) and
    lagged like the motors (``thrust_tau_s``) and ``c`` the linear drag / mass. The accelerometer
    becomes a measurement of that model, ``f_z = -k_T T_lag - c w + b_az`` (``w`` body z
    velocity), which keeps ``k_T`` and ``vz`` honest. On PX4 SIH this model explains the measured
    specific force to ~0.05 m/s^2, so vz is ~3x and z ~1.5x better than in ``accel`` mode.

The thrust model is used only while it explains the accelerometer: commanded thrust fresh and
above ``thrust_min_model`` (airborne, our commands driving the motors), the low-passed residual
of the accelerometer against the model within ``thrust_gate_m_s2`` for ``thrust_settle_s``, and
the vehicle not held on the ground. A touchdown, a PX4 failsafe flying the vehicle, saturated
motors or a wrong ``k_T`` all show as a residual and fall back to ``accel`` at once. All but one
touchdown: at the command of a steady descent the ground holds the vehicle with zero acceleration,
which is what the model expects of the descent; if the accelerometer missed the stop (a lost
sample; PX4 SIH stops the vehicle without an impulse) only the altimeter can tell. Its innovation
then drifts at the model's speed error, where an origin step is a constant: the gated altimeter is
judged by that drift (``alt_jump_max_drift_m_s``).

On the ground before the first take-off (``ground_lock``) the height is pinned to 0 and the
vertical speed to 0, so the altimeter and GPS offsets are learnt; disarmed on the ground
afterwards (``at_rest``), only the speed is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from services.px4.clock import clock_went_back

NAMES = ("z_ned_m", "vz_ned_m_s", "accel_bias_z_m_s2", "thrust_gain_m_s2", "alt_offset_m", "gps_offset_m")
Z, VZ, BA, KT, BB, BG = range(6)
N = 6


@dataclass(frozen=True)
class VerticalParams:
    """Noise and model constants (units in the names; ``rt_hz`` = per sqrt(Hz))."""

    gravity_m_s2: float = 9.80665
    accel_noise_m_s2_rt_hz: float = 0.09  # accel mode: vz random walk from the accelerometer's white noise
    z_noise_m_rt_hz: float = 0.0005
    accel_bias_rw_m_s3_rt_hz: float = 0.002
    drag_coeff_1_s: float = 1.0  # linear drag / mass (PX4 SIH: SIH_KDV 1 N/(m/s) on 1 kg)
    attitude_consider_tau_s: float = 1.0
    clip_accel_noise_m_s2_rt_hz: float = 2.0
    # thrust model
    thrust_model: bool = True
    thrust_gain_init_m_s2: float = 19.6  # g / 0.5 hover thrust
    thrust_gain_sigma_m_s2: float = 4.0
    thrust_gain_rw_m_s3_rt_hz: float = 0.01
    thrust_model_noise_m_s2_rt_hz: float = 0.01  # thrust mode: vz random walk (model error)
    thrust_tau_s: float = 0.05  # motor time constant (PX4 SIH: SIH_T_TAU)
    thrust_delay_s: float = 0.015  # command -> motors (PX4's rate loop, mixer, transport)
    thrust_min_model: float = 0.2  # below this commanded thrust the model is not used (ground, idle)
    thrust_gate_m_s2: float = 1.0  # |low-passed accel residual| above this: model not valid
    thrust_residual_tau_s: float = 0.1
    thrust_settle_s: float = 0.2  # residual within the gate this long before the model is used
    thrust_stale_s: float = 0.1  # no thrust command this long (PX4 time): model not used
    accel_z_meas_m_s2: float = 1.0  # accelerometer z noise per sample as a measurement of the model
    # altimeter (barometer, or PX4 local z) and GPS
    alt_meas_m: float = 0.065
    alt_offset_rw_m_rt_hz: float = 0.0005  # in flight (barometer drift)
    alt_offset_rw_ground_m_rt_hz: float = 0.02  # held on the ground: follows PX4's boot-time baro calibration
    gps_alt_meas_m: float = 0.5
    gps_offset_rw_m_rt_hz: float = 0.002
    gate_sigma: float = 5.0  # altimeter / GPS innovations beyond this many sigma are not fused
    alt_jump_s: float = 1.0  # the altimeter gated this long: it jumped (re-referenced: b_alt takes the step)
    alt_jump_ground_s: float = 0.3  # ... the same held on the ground, where the height is known to be 0
    # in thrust mode the altimeter gated this long is judged by its innovation's drift: a constant is
    # an origin step; drifting faster than alt_jump_max_drift_m_s, a speed error (a touchdown the
    # accelerometer did not show: the model cannot tell standing on the ground from a steady
    # descent). 1.5 s of a 10 Hz barometer of 6.5 cm give the drift to ~0.04 m/s (1 sigma)
    alt_jump_thrust_s: float = 1.5
    alt_jump_max_drift_m_s: float = 0.1
    thrust_holdoff_s: float = 2.0  # after such a speed error, the thrust model waits this long
    # k_T learnt wrong (a transient when the model first engaged) puts every residual out of the gate,
    # and k_T is only learnt in the model: airborne on our commands with the residual out of the gate
    # for thrust_relearn_s, a steady k_T implied by the accelerometer (its two halves within
    # thrust_relearn_spread_m_s2) replaces it
    thrust_relearn_s: float = 3.0
    thrust_relearn_spread_m_s2: float = 0.5
    thrust_relearn_sigma_m_s2: float = 0.5
    # after an altimeter reset (its origin moved: PX4 recalibrated its barometer) the samples of
    # this window re-learn the altimeter's offset and none moves the height: PX4 announces the new
    # calibration a sample or two before its pressure altitude shows it, so the samples of the
    # first alt_reset_skip_s only follow the newest reading, and the offset is the mean of the rest
    # (a step of any size, within the gate or beyond it, never becomes height). The window stays
    # short: the height coasts on the model meanwhile, and a reset in the take-off transient learnt
    # the model's drift over a 1 s window into the offset for the rest of the flight (a CI flight
    # on PX4 over uORB held 6 cm off); after it the altimeter is fused again with the offset's
    # variance still wide, so the filter shares the next innovations between offset and height.
    # Replayed on three real-PX4 recordings with a 0.7 m recalibration injected 0.3-15 s after
    # take-off (bench/replay_estimator.py --baro-reset), z RMSE 0.044/0.060/0.061 m -> 0.044/
    # 0.049/0.050 m for 1.0 -> 0.35 s
    alt_reset_window_s: float = 0.35
    alt_reset_skip_s: float = 0.3
    ground_z_meas_m: float = 0.005
    ground_vz_meas_m_s: float = 0.01
    init_vz_sigma_m_s: float = 0.1
    init_accel_bias_sigma_m_s2: float = 0.1
    gap_accel_sigma_m_s2: float = 2.0  # lost IMU samples in accel mode: unknown acceleration
    # ... in thrust mode: PX4 keeps flying the last command, which the model knows
    gap_model_sigma_m_s2: float = 0.2
    max_latency_s: float = 0.1  # altimeter latency compensation bound


def _slope(samples: list[tuple[int, float]]) -> float:
    """Least-squares slope (per second) of (t_us, value) samples; 0 for fewer than 3."""
    n = len(samples)
    if n < 3:
        return 0.0
    t_mean = sum(t for t, _ in samples) / n
    v_mean = sum(v for _, v in samples) / n
    stt = sum((t - t_mean) ** 2 for t, _ in samples)
    if stt <= 0.0:
        return 0.0
    return sum((t - t_mean) * (v - v_mean) for t, v in samples) / stt * 1e6


def _sym_update(P: list[list[float]], x: list[float], H: dict[int, float], y: float, r: float) -> float:
    """Scalar Kalman update with a sparse H; returns the innovation variance. With the optimal gain
    the Joseph form equals ``P - h h^T / s`` (``h = P H^T``), computed here on the upper triangle
    and mirrored (symmetric by construction)."""
    items = tuple(H.items())
    ph = [0.0] * N
    for i in range(N):
        row = P[i]
        acc = 0.0
        for j, h in items:
            acc += row[j] * h
        ph[i] = acc
    s = r
    for j, h in items:
        s += ph[j] * h
    inv = 1.0 / s
    gy = y * inv
    for i in range(N):
        x[i] += ph[i] * gy
        a = ph[i] * inv
        row = P[i]
        for j in range(i, N):
            v = row[j] - a * ph[j]
            row[j] = v
            P[j][i] = v
    return s


class VerticalFilter:
    def __init__(self, params: VerticalParams | None = None) -> None:
        self.p = params or VerticalParams()
        self.x = [0.0] * N
        self.P = [[0.0] * N for _ in range(N)]
        self.mode = "accel"
        self.alt_initialised = False
        self._alt_seen = False
        self.gps_initialised = False
        # pinned to z = 0 on the take-off ground: set once PX4 says disarmed on the ground before the
        # first arming (never for a filter started in flight), released at the take-off
        self.ground_lock = False
        self.at_rest = False  # disarmed on the ground: vz = 0
        self.armed = False
        self._c33 = 1.0  # cos(roll) cos(pitch) of the last step (for coasting)
        # thrust commands: (PX4 time us, thrust), oldest first; the lagged thrust state
        self._thrust: list[tuple[int, float]] = []
        self.thrust_lag = 0.0
        self._resid_lp = 0.0
        self._model_ok_since: int | None = None
        self._alt_gated_since: int | None = None
        self._gated_inn: list[tuple[int, float]] = []  # (t_us, innovation) while gated: step or ramp?
        self._reref_until_us = self._reref_from_us = -(1 << 62)
        self._reref_n = 0  # samples averaged into the re-learnt offset so far
        self._model_blocked_until_us = -(1 << 62)
        # k_T implied by the accelerometer while the model is out of the gate: since, sums of the two halves
        self._relearn_since: int | None = None
        self._relearn_sums = [0.0, 0.0, 0.0, 0.0]  # first half: sum, count; second half: sum, count
        self.thrust_gain_relearns = 0
        self.alt_jumps = 0
        self.speed_errors = 0  # of those in thrust mode, the ones that were a speed error
        self.inn_alt = math.nan
        self.nis_alt = math.nan
        self.inn_gps = math.nan
        self.gps_updates = 0
        self.gps_gated = 0
        self.alt_gated = 0
        self.model_steps = 0
        self.reset(0.0)

    def reset(self, z: float) -> None:
        p = self.p
        self.x = [z, 0.0, 0.0, p.thrust_gain_init_m_s2, 0.0, 0.0]
        P = [[0.0] * N for _ in range(N)]
        P[Z][Z] = p.alt_meas_m ** 2
        P[VZ][VZ] = p.init_vz_sigma_m_s ** 2
        P[BA][BA] = p.init_accel_bias_sigma_m_s2 ** 2
        P[KT][KT] = p.thrust_gain_sigma_m_s2 ** 2
        P[BB][BB] = 1.0
        P[BG][BG] = 1.0
        self.P = P
        self.alt_initialised = False
        self._alt_seen = False
        self.gps_initialised = False
        self.mode = "accel"
        self._model_ok_since = None
        self._resid_lp = 0.0
        self._alt_gated_since = None
        self._gated_inn.clear()
        # times on the sample clock: a reset may come with a new clock (PX4 rebooted)
        self._reref_until_us = self._reref_from_us = self._model_blocked_until_us = -(1 << 62)
        self._relearn_since = None
        self._thrust.clear()
        self.thrust_lag = 0.0

    # --- inputs ---------------------------------------------------------------------------

    def add_thrust(self, t_us: int, thrust: float) -> None:
        """A collective thrust command (0..1) in effect from PX4 time ``t_us``."""
        if not (math.isfinite(thrust) and 0.0 <= thrust <= 1.0):
            return
        buf = self._thrust
        if buf and t_us < buf[-1][0]:
            if not clock_went_back(buf[-1][0], t_us):
                return  # out of order
            buf.clear()  # PX4's clock restarted (a reboot): the old commands are on the old clock
        buf.append((t_us, thrust))
        if len(buf) > 256:
            del buf[:128]

    def _thrust_at(self, t_us: int) -> float | None:
        """The command in effect at ``t_us`` (None: none recent enough)."""
        buf = self._thrust
        for i in range(len(buf) - 1, -1, -1):
            tc, th = buf[i]
            if tc <= t_us:
                if t_us - tc > self.p.thrust_stale_s * 1e6:
                    return None
                return th
        return None

    # --- propagation ----------------------------------------------------------------------

    def predict(self, t_us: int, dt: float, ax: float, ay: float, az: float, sph: float, cph: float,
                sth: float, cth: float, w_body: float, att_var_vz: float, clipped: bool) -> None:
        """One IMU step. ``ax, ay, az`` body specific force, ``sph..cth`` the roll/pitch sines and
        cosines after the attitude step, ``w_body`` the body z velocity, ``att_var_vz`` the
        attitude uncertainty seen as vertical-acceleration variance density."""
        p = self.p
        x = self.x
        P = self.P
        g = p.gravity_m_s2
        c = p.drag_coeff_1_s
        c33 = cph * cth
        self._c33 = c33
        # the lagged thrust (motors), from the command in effect thrust_delay_s ago (kept also with
        # the model off: it tells the take-off)
        cmd = self._thrust_at(t_us - int(p.thrust_delay_s * 1e6))
        if cmd is not None:
            a = dt / p.thrust_tau_s
            self.thrust_lag += (a if a < 1.0 else 1.0) * (cmd - self.thrust_lag)
        if self.ground_lock and self.armed and self.thrust_lag >= p.thrust_min_model:
            self.ground_lock = False  # taking off: checked on every step, not only when PX4's status comes
        resid = az - x[BA] + x[KT] * self.thrust_lag + c * w_body  # accelerometer minus thrust model
        lp = dt / p.thrust_residual_tau_s
        self._resid_lp += (lp if lp < 1.0 else 1.0) * (resid - self._resid_lp)
        usable = (p.thrust_model and cmd is not None and not clipped and not self.ground_lock and not self.at_rest
                  and self.thrust_lag >= p.thrust_min_model and t_us >= self._model_blocked_until_us)
        model = usable and abs(self._resid_lp) < p.thrust_gate_m_s2
        if usable and not model:
            self._relearn_thrust_gain(t_us, resid)
        else:
            self._relearn_since = None
        if model:
            if self._model_ok_since is None:
                self._model_ok_since = t_us
            model = t_us - self._model_ok_since >= p.thrust_settle_s * 1e6
        else:
            self._model_ok_since = None
        self.mode = "thrust" if model else "accel"

        # F: z' = z + vz dt; vz' = vz + a dt (a: thrust model or measured specific force)
        if model:
            self.model_steps += 1
            acc = g - c33 * x[KT] * self.thrust_lag - c * x[VZ]
            f11 = 1.0 - c * dt
            f_k = -c33 * self.thrust_lag * dt  # d vz / d k_T
            f_b = 0.0
            q_vz = p.thrust_model_noise_m_s2_rt_hz ** 2 * dt
        else:
            acc = sph * cth * ay - sth * ax + c33 * (az - x[BA]) + g
            f11 = 1.0
            f_k = 0.0
            f_b = -c33 * dt  # d vz / d b_az
            q_vz = (p.accel_noise_m_s2_rt_hz ** 2 + (p.clip_accel_noise_m_s2_rt_hz ** 2 if clipped else 0.0)
                    + p.attitude_consider_tau_s * att_var_vz) * dt
            if clipped:  # a clipped sample lost part of its velocity change (a hard touchdown)
                q_vz += x[VZ] * x[VZ]
        x[Z] += x[VZ] * dt
        x[VZ] += acc * dt
        # P = F P F^T + Q with F = I except row Z: [1, dt, ...], row VZ: [0, f11, f_b, f_k, 0, 0]
        pz, pv = P[Z], P[VZ]
        rz = [a + dt * b for a, b in zip(pz, pv, strict=True)]
        if model:  # f_b = 0
            rv = [f11 * b + f_k * k for b, k in zip(pv, P[KT], strict=True)]
        else:  # f11 = 1, f_k = 0
            rv = [b + f_b * a for b, a in zip(pv, P[BA], strict=True)]
        P[Z] = rz
        P[VZ] = rv
        for j in range(2, N):
            row = P[j]
            row[Z] = rz[j]
            row[VZ] = rv[j]
        pzz = rz[Z] + dt * rz[VZ]
        pzv = f11 * rz[VZ] + f_b * rz[BA] + f_k * rz[KT]
        pvv = f11 * rv[VZ] + f_b * rv[BA] + f_k * rv[KT]
        P[Z][Z] = pzz
        P[Z][VZ] = P[VZ][Z] = pzv
        P[VZ][VZ] = pvv
        P[Z][Z] += p.z_noise_m_rt_hz ** 2 * dt
        P[VZ][VZ] += q_vz
        P[BA][BA] += p.accel_bias_rw_m_s3_rt_hz ** 2 * dt
        if model:
            P[KT][KT] += p.thrust_gain_rw_m_s3_rt_hz ** 2 * dt
        # the altimeter's offset may follow PX4's boot-time calibration only while held disarmed on the ground
        rw_alt = p.alt_offset_rw_ground_m_rt_hz if self.ground_lock and not self.armed else p.alt_offset_rw_m_rt_hz
        P[BB][BB] += rw_alt ** 2 * dt
        P[BG][BG] += p.gps_offset_rw_m_rt_hz ** 2 * dt

        if model:  # the accelerometer as a measurement of the thrust model
            h = {VZ: -c / c33 if c33 > 0.3 else -c, BA: 1.0, KT: -self.thrust_lag}
            _sym_update(P, x, h, resid, p.accel_z_meas_m_s2 ** 2)
        if self.ground_lock:
            _sym_update(P, x, {Z: 1.0}, -x[Z], p.ground_z_meas_m ** 2)
        if self.ground_lock or self.at_rest:
            _sym_update(P, x, {VZ: 1.0}, -x[VZ], p.ground_vz_meas_m_s ** 2)

    def _relearn_thrust_gain(self, t_us: int, resid: float) -> None:
        """Airborne on our commands, the model out of the gate: collect the k_T that would explain
        the accelerometer (``resid = (k_T - k_T') T_lag``); after ``thrust_relearn_s``, if it held
        steady, it replaces k_T (its covariance reopened, correlations dropped)."""
        p = self.p
        x, P = self.x, self.P
        implied = x[KT] - resid / self.thrust_lag
        if self._relearn_since is None:
            self._relearn_since = t_us
            self._relearn_sums = [0.0, 0.0, 0.0, 0.0]
        sums = self._relearn_sums
        half = 0 if t_us - self._relearn_since < p.thrust_relearn_s * 5e5 else 2
        sums[half] += implied
        sums[half + 1] += 1.0
        if t_us - self._relearn_since < p.thrust_relearn_s * 1e6:
            return
        self._relearn_since = None
        if sums[1] < 10 or sums[3] < 10:
            return
        first, second = sums[0] / sums[1], sums[2] / sums[3]
        k = 0.5 * (first + second)
        init = p.thrust_gain_init_m_s2
        if abs(first - second) > p.thrust_relearn_spread_m_s2 or not (0.5 * init <= k <= 2.0 * init):
            return  # not a wrong gain: something else drives the vehicle (PX4 itself, the ground)
        self.thrust_gain_relearns += 1
        x[KT] = k
        for j in range(N):
            if j != KT:
                P[KT][j] = P[j][KT] = 0.0
        P[KT][KT] = p.thrust_relearn_sigma_m_s2 ** 2
        self._resid_lp = 0.0

    def coast(self, gap_s: float) -> None:
        """Lost IMU samples: predict over the missing time. In thrust mode the model carries the
        vehicle (the last command is what PX4 flew meanwhile); in accel mode the acceleration of
        the lost samples is unknown."""
        if gap_s <= 0.0:
            return
        p = self.p
        x, P = self.x, self.P
        T = gap_s
        if self.mode == "thrust":
            acc = p.gravity_m_s2 - self._c33 * x[KT] * self.thrust_lag - p.drag_coeff_1_s * x[VZ]
            sigma_a = p.gap_model_sigma_m_s2
        else:
            acc = 0.0
            sigma_a = p.gap_accel_sigma_m_s2
        qa = sigma_a ** 2 * T  # a constant unknown acceleration of sigma_a over the gap
        x[Z] += x[VZ] * T + 0.5 * acc * T * T
        x[VZ] += acc * T
        rz = [P[Z][j] + T * P[VZ][j] for j in range(N)]
        for j in range(N):
            P[Z][j] = P[j][Z] = rz[j]
        P[Z][Z] = rz[Z] + T * rz[VZ]
        P[Z][Z] += qa * T ** 3 / 4.0
        P[Z][VZ] = P[VZ][Z] = P[Z][VZ] + qa * T * T / 2.0
        P[VZ][VZ] += qa * T + p.accel_noise_m_s2_rt_hz ** 2 * T
        # the random walks of the lost time, as predict() adds them
        P[Z][Z] += p.z_noise_m_rt_hz ** 2 * T
        P[BA][BA] += p.accel_bias_rw_m_s3_rt_hz ** 2 * T
        if self.mode == "thrust":
            P[KT][KT] += p.thrust_gain_rw_m_s3_rt_hz ** 2 * T
        rw_alt = p.alt_offset_rw_ground_m_rt_hz if self.ground_lock and not self.armed else p.alt_offset_rw_m_rt_hz
        P[BB][BB] += rw_alt ** 2 * T
        P[BG][BG] += p.gps_offset_rw_m_rt_hz ** 2 * T

    # --- measurements ---------------------------------------------------------------------

    def altimeter(self, t_us: int, z_meas: float, latency_s: float) -> tuple[bool, bool]:
        """One altimeter sample (down, m, in the altimeter's own origin). Returns (fused, gated)."""
        p = self.p
        x, P = self.x, self.P
        lat = min(max(latency_s, 0.0), p.max_latency_s)
        if not self.alt_initialised:
            if self._alt_seen:  # a reset (re-reference), not the first sample
                self._reref_until_us = t_us + int(p.alt_reset_window_s * 1e6)
                self._reref_from_us = t_us + int(p.alt_reset_skip_s * 1e6)
                self._reref_n = 0
            self._alt_seen = True
            x[BB] = z_meas - (x[Z] - x[VZ] * lat)
            P[BB][BB] = p.alt_meas_m ** 2 + P[Z][Z]
            for j in range(N):
                if j != BB:
                    P[BB][j] = P[j][BB] = 0.0
            self.alt_initialised = True
            return True, False
        h = {Z: 1.0, VZ: -lat, BB: 1.0}
        y = z_meas - (x[Z] - lat * x[VZ] + x[BB])
        s = P[Z][Z] - 2 * lat * P[Z][VZ] + lat * lat * P[VZ][VZ] + 2 * P[Z][BB] - 2 * lat * P[VZ][BB] + P[BB][BB]
        s += p.alt_meas_m ** 2
        self.inn_alt = y
        self.nis_alt = y * y / s
        if t_us <= self._reref_until_us:  # just after a reset: the sample re-learns the offset only
            if t_us < self._reref_from_us:
                x[BB] += y  # the step may show in any of these: follow the newest
            else:
                self._reref_n += 1
                x[BB] += y / self._reref_n  # the running mean of the settled samples
                P[BB][BB] = p.alt_meas_m ** 2 / self._reref_n + P[Z][Z]
            return False, False
        if self.nis_alt > p.gate_sigma ** 2:
            self.alt_gated += 1
            if self._alt_gated_since is None:
                self._alt_gated_since = t_us
                self._gated_inn.clear()
            self._gated_inn.append((t_us, y))
            if t_us - self._alt_gated_since > self._jump_after_s() * 1e6:
                self._alt_gated_since = None
                self.alt_jumps += 1
                drift = _slope(self._gated_inn)
                if self.ground_lock or (self.mode == "thrust" and abs(drift) <= p.alt_jump_max_drift_m_s):
                    # the thrust model and the accelerometer agree (or the vehicle sits on the
                    # ground) and the disagreement is a constant: the altimeter's origin moved (a
                    # recalibration), not the vehicle: b_alt takes the step
                    x[BB] += y
                    P[BB][BB] += y * y
                    return False, True
                # accel mode, or a drifting disagreement (the model's speed is wrong: a touchdown
                # whose stop the accelerometer never showed): reopen the height and speed
                # (correlations dropped) and fuse this sample
                T = p.alt_jump_s
                P[Z][Z] += y * y
                if self.mode == "thrust":
                    # the innovation falls as fast as the model's speed is wrong: take that out now
                    # (the altimeter alone would ring it out over seconds), and leave the model
                    self.speed_errors += 1
                    x[VZ] += drift
                    P[VZ][VZ] = max(P[VZ][VZ], p.init_vz_sigma_m_s ** 2)
                    self._model_blocked_until_us = t_us + int(p.thrust_holdoff_s * 1e6)
                    self._model_ok_since = None
                    self.mode = "accel"
                else:
                    P[VZ][VZ] = max(P[VZ][VZ], p.init_vz_sigma_m_s ** 2, y * y / (T * T))
                for j in range(N):
                    for i in (Z, VZ):
                        if j != i:
                            P[i][j] = P[j][i] = 0.0
                _sym_update(P, x, h, y, p.alt_meas_m ** 2)
                return True, True
            return False, True
        self._alt_gated_since = None
        _sym_update(P, x, h, y, p.alt_meas_m ** 2)
        return True, False

    def _jump_after_s(self) -> float:
        p = self.p
        if self.ground_lock:
            return p.alt_jump_ground_s
        return p.alt_jump_thrust_s if self.mode == "thrust" else p.alt_jump_s

    def gps_altitude(self, alt_msl_m: float, v_acc_m: float) -> bool:
        """One GPS altitude (AMSL, m). Returns whether it was fused."""
        p = self.p
        x, P = self.x, self.P
        z_meas = -alt_msl_m
        if not self.gps_initialised:
            x[BG] = z_meas - x[Z]
            P[BG][BG] = p.gps_alt_meas_m ** 2 + P[Z][Z]
            for j in range(N):
                if j != BG:
                    P[BG][j] = P[j][BG] = 0.0
            self.gps_initialised = True
            return True
        r = p.gps_alt_meas_m ** 2
        y = z_meas - (x[Z] + x[BG])
        s = P[Z][Z] + 2 * P[Z][BG] + P[BG][BG] + r
        self.inn_gps = y
        if y * y / s > p.gate_sigma ** 2:
            self.gps_gated += 1
            return False
        _sym_update(P, x, {Z: 1.0, BG: 1.0}, y, r)
        self.gps_updates += 1
        return True

    def finite(self) -> bool:
        x, P = self.x, self.P
        s = (x[0] + x[1] + x[2] + x[3] + x[4] + x[5] + P[0][0] + P[1][1] + P[2][2] + P[3][3] + P[4][4]
             + P[5][5])
        return s - s == 0.0

    def covariance_upper(self) -> tuple[float, ...]:
        P = self.P
        return tuple(P[i][j] for i in range(N) for j in range(i, N))

    def load(self, x: list[float], upper: list[float] | tuple[float, ...]) -> None:
        self.x = [float(v) for v in x]
        P = [[0.0] * N for _ in range(N)]
        k = 0
        for i in range(N):
            for j in range(i, N):
                P[i][j] = P[j][i] = float(upper[k])
                k += 1
        self.P = P
