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
sample; PX4 SIH stops the vehicle without an impulse) only the altimeter can tell. Fused, it holds
the height a steady distance behind the model's drift: the innovation's one-sided mean
(``alt_bias_*``) is the speed error, taken out and the model left (``speed_errors``); once gated,
its innovation drifts at the model's speed error, where an origin step is a constant: the gated
altimeter is judged by that drift (``alt_jump_max_drift_m_s``).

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
# the vertical drag (linear drag / mass, 1/s): a state of this filter only (the estimate's state
# vector and covariance keep the six above; identity() says the drag)
C = 6
N_PUBLIC = 6
N = 7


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
    # ... and a speed error the gate never sees: fusing the altimeter holds the height a steady
    # distance behind the model's drift, below the gate (0.3 m/s on the ground: 0.2 m, 3 sigma, for
    # ten seconds in a flight over a lossy link). In thrust mode the altimeter innovation's mean
    # (low-passed over alt_bias_tau_s) beyond alt_bias_max_m and beyond alt_bias_sigmas of its own
    # spread (the innovations' variance about it, low-passed alike: a noisier altimeter than
    # configured is not a speed error) is such an error
    alt_bias_tau_s: float = 1.0
    alt_bias_max_m: float = 0.1
    alt_bias_sigmas: float = 5.0
    thrust_holdoff_s: float = 2.0  # after such a speed error, the thrust model waits this long
    # k_T learnt wrong (a transient when the model first engaged) puts every residual out of the gate,
    # and k_T is only learnt in the model: airborne on our commands with the residual out of the gate
    # for thrust_relearn_s, a steady k_T implied by the accelerometer (its two halves within
    # thrust_relearn_spread_m_s2) replaces it
    thrust_relearn_s: float = 3.0
    thrust_relearn_spread_m_s2: float = 0.5
    thrust_relearn_sigma_m_s2: float = 0.5
    # identification in flight (thrust_id): once the vehicle is airborne (thrust_id_height_m above
    # the take-off ground by the accelerometer-driven estimate; a filter that never saw the
    # take-off ground: on thrust_id_window_s of a steady gain) k_T, unless the model already
    # explains the accelerometer, starts from the gain the accelerometer implies, and the drag's
    # fit starts (from drag_coeff_1_s +- drag_sigma_1_s); the model keeps drag_coeff_1_s, fixed,
    # until the fit knows the drag (below); both keep being learnt. Off: k_T from
    # thrust_gain_init_m_s2 only, the drag fixed
    thrust_id: bool = True
    thrust_id_height_m: float = 0.3
    thrust_id_window_s: float = 0.4
    drag_sigma_1_s: float = 1.0
    drag_rw_1_s2_rt_hz: float = 0.002
    drag_max_1_s: float = 5.0
    # the drag is fitted (IdentFit: k_T and c from the accelerometer against the strapdown
    # channel's speed, from wide priors) and the model takes the fit's once it knows it to
    # drag_known_sigma_1_s; its uncertainty (at least drag_consider_share of it) stays a consider
    # parameter of the filter
    thrust_id_gain_sigma_m_s2: float = 30.0
    drag_known_sigma_1_s: float = 0.2
    drag_consider_share: float = 0.1
    thrust_id_reopen_s: float = 0.5  # the fit out of its gate this long: it starts again
    # the fit's regressor, the strapdown channel's speed, is wrong by its own sigma (PX4 SIH: 0.07-0.08
    # m/s) for about this long (its errors' autocorrelation: ~0.4 at 0.5 s on four real-PX4 recordings):
    # not white. Each sample's drag term c w_sd is then as unsure as 2 tau c^2 P_vv / dt of white noise;
    # fitted as exact, the fit held k_T to +-0.1 where it was 2.4 % off (50.5 where the vehicle has
    # 49.3, light and powerful: c w_sd of a 0.1 m/s speed error is 0.17 m/s^2, a hover's 0.2 thrust
    # turns that into 0.9 of k_T) and handed it to the model, which had it right
    thrust_id_speed_corr_s: float = 0.5
    # what the fit cannot know of k_T however long it fits (the thrust model's own error: the motors'
    # lag and delay in transients, PX4's mixer), a share of it: added to the fit's variance where the
    # model's k_T is judged against it and when the model takes it. Small: on a vehicle with little
    # drag a k_T error of 1 % is a speed error of 0.2 m/s (heavy and weak, batch sim: 1 % here held
    # a wrong k_T, the hold 0.43 m RMS)
    thrust_id_gain_floor_share: float = 0.003
    # ... the model's k_T this many sigma (both) from the fit's, that long: it takes the fit's
    thrust_id_gain_gate_sigma: float = 4.0
    thrust_id_gain_better: float = 2.0  # ... or the fit's sigma this many times smaller: at once
    # a k_T outside this is no multirotor flying on our commands (hover thrust 0.95 .. 0.1)
    thrust_gain_min_m_s2: float = 10.3
    thrust_gain_max_m_s2: float = 98.0
    # once identified, the model is used down to this share of the hover thrust (at most
    # thrust_min_model: a powerful vehicle descends on commands below 0.2)
    thrust_min_model_hover_share: float = 0.4
    hover_converged_sigma: float = 0.01  # identity().converged: the hover thrust known to this (1 sigma)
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
    # added to every altimeter sample's own latency (its t_us to the IMU step that fuses it): a
    # latency its time stamp does not show (PX4 over MAVLink: HIGHRES_IMU's pressure altitude
    # carries the IMU's time, the barometer's value is ~23 ms older on PX4 SIH)
    alt_latency_s: float = 0.0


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
    c, pcc = x[C], P[C][C]
    for i in range(N):
        x[i] += ph[i] * gy
        a = ph[i] * inv
        row = P[i]
        for j in range(i, N):
            v = row[j] - a * ph[j]
            row[j] = v
            P[j][i] = v
    # the drag is a consider parameter (Schmidt): its uncertainty shapes every gain, but no
    # measurement moves it or shrinks it (learnt as a state, a speed error of a climb went into it
    # and back: the accelerometer's drag term makes c w, not c and w, observable); it is the fit's
    x[C], P[C][C] = c, pcc
    return s


@dataclass(frozen=True)
class VerticalIdentity:
    """What the vertical channel has learnt of the vehicle (NaN: not yet). The field names are
    ``schemas.messages.VehicleIdentity``'s: ``VehicleIdentity(**dataclasses.asdict(identity))``
    fills all of it but the horizontal drag."""

    hover_thrust: float = math.nan  # g / k_T: the collective that holds the vehicle level and still
    thrust_gain_m_s2: float = math.nan  # k_T: specific force per unit of collective
    motor_tau_s: float = math.nan  # the motors' lag: assumed (thrust_tau_s), not identified
    drag_z_1_s: float = math.nan  # vertical linear drag / mass, once climbs and descents have told it
    thrust_to_weight: float = math.nan  # k_T / g: at full collective
    converged: bool = False  # the hover thrust known to hover_converged_sigma (1 sigma)


class IdentFit:
    """Recursive least squares (a Kalman filter on constant parameters with a slow random walk)
    of the accelerometer's thrust model, ``y = -(f_z - b_az) = k_T T_lag + c w``: the thrust gain
    ``k_T`` and the vertical drag ``c`` (linear drag / mass), ``w`` the body z velocity. Hovering
    (``w`` ~ 0) it gives k_T, the hover thrust, at once; climbs and descents separate the drag."""

    def __init__(self, k0: float, sigma_k: float, c0: float, sigma_c: float) -> None:
        self.x = [k0, c0]
        self.P = [[sigma_k * sigma_k, 0.0], [0.0, sigma_c * sigma_c]]
        self.since_us: int | None = None  # first sample fitted
        self.out_since_us: int | None = None  # samples out of the fit's gate since
        self.samples = 0
        self.inn_lp = 0.0  # low-passed innovation (a touchdown, PX4 flying by itself: not fitted)

    def innovation(self, lag: float, w: float, y: float, r: float) -> tuple[float, float]:
        """(innovation, its variance) of a sample."""
        x, P = self.x, self.P
        s = lag * lag * P[0][0] + 2.0 * lag * w * P[0][1] + w * w * P[1][1] + r
        return y - (x[0] * lag + x[1] * w), s

    def update(self, t_us: int, dt: float, lag: float, w: float, y: float, r: float, q_k: float,
               q_c: float) -> None:
        x, P = self.x, self.P
        P[0][0] += q_k * dt
        P[1][1] += q_c * dt
        inn, s = self.innovation(lag, w, y, r)
        ph0 = P[0][0] * lag + P[0][1] * w
        ph1 = P[1][0] * lag + P[1][1] * w
        k0, k1 = ph0 / s, ph1 / s
        x[0] += k0 * inn
        x[1] += k1 * inn
        p00 = P[0][0] - k0 * ph0
        p01 = P[0][1] - k0 * ph1
        p11 = P[1][1] - k1 * ph1
        P[0][0], P[0][1], P[1][0], P[1][1] = p00, p01, p01, p11
        if self.since_us is None:
            self.since_us = t_us
        self.samples += 1


class Strapdown:
    """Height and vertical speed from the rotated accelerometer alone, corrected by the altimeter
    (a 2-state Kalman filter): a vertical speed that owes nothing to the thrust model. The fit's
    regressor: the model's own speed is kept consistent with the accelerometer through the drag
    term (``f_z = ... - c w``), so a fit on it would confirm any drag it is given."""

    def __init__(self, accel_noise_m_s2_rt_hz: float) -> None:
        self.q = accel_noise_m_s2_rt_hz ** 2
        self.z = self.vz = 0.0
        self.P = [[1.0, 0.0], [0.0, 1.0]]

    def reset(self, z: float, z_var: float, vz_var: float) -> None:
        self.z, self.vz = z, 0.0
        self.P = [[z_var, 0.0], [0.0, vz_var]]

    def predict(self, dt: float, acc: float, extra_vz_var: float) -> None:
        P = self.P
        self.z += self.vz * dt
        self.vz += acc * dt
        p01 = P[0][1] + dt * P[1][1]
        P[0][0] += dt * (P[0][1] + p01)
        P[0][1] = P[1][0] = p01
        P[1][1] += self.q * dt + extra_vz_var

    def fuse(self, y: float, h_vz: float, r: float) -> None:
        """A measurement ``z + h_vz vz`` with innovation ``y`` and variance ``r``."""
        P = self.P
        ph0 = P[0][0] + h_vz * P[0][1]
        ph1 = P[1][0] + h_vz * P[1][1]
        s = ph0 + h_vz * ph1 + r
        k0, k1 = ph0 / s, ph1 / s
        self.z += k0 * y
        self.vz += k1 * y
        p00 = P[0][0] - k0 * ph0
        p01 = P[0][1] - k0 * ph1
        p11 = P[1][1] - k1 * ph1
        P[0][0], P[0][1], P[1][0], P[1][1] = p00, p01, p01, p11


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
        self._inn_mean = 0.0  # thrust mode: the altimeter innovation low-passed (alt_bias_tau_s),
        self._inn_var = 0.0  # its variance about that mean, low-passed alike
        self._inn_t_us: int | None = None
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
        # identification in flight: open (the drag a state, k_T started from the accelerometer if
        # the model did not already explain it) since; the take-off ground seen (z is the height
        # above it); the k_T the accelerometer implies, collected for a filter that never saw it
        self.id_open_us: int | None = None
        self.thrust_gain_identified = 0
        self._lock_seen = False
        self._id_since: int | None = None
        self._id_sums = [0.0, 0.0, 0.0, 0.0]
        self._gain_off_since: int | None = None  # the model's k_T out of the fit's gate since
        self._drag_handed = False  # the fit has handed the model its drag (once known)
        # the drag's fit (from the accelerometer against the strapdown channel's speed)
        self.fit = self._new_fit()
        self.fit_restarts = 0
        self._fit_b = 0.0
        self.strapdown = Strapdown(self.p.accel_noise_m_s2_rt_hz)
        self.reset(0.0)

    def reset(self, z: float) -> None:
        """A fresh state; what was identified in flight (k_T, the drag) is kept: the vehicle has
        not changed."""
        p = self.p
        kt, pkk, c, pcc = p.thrust_gain_init_m_s2, p.thrust_gain_sigma_m_s2 ** 2, p.drag_coeff_1_s, 0.0
        if self.id_open_us is not None:
            kt, pkk, c, pcc = self.x[KT], self.P[KT][KT], self.x[C], self.P[C][C]  # (pcc 0 until the fit knew it)
        self.x = [z, 0.0, 0.0, kt, 0.0, 0.0, c]
        P = [[0.0] * N for _ in range(N)]
        P[Z][Z] = p.alt_meas_m ** 2
        P[VZ][VZ] = p.init_vz_sigma_m_s ** 2
        P[BA][BA] = p.init_accel_bias_sigma_m_s2 ** 2
        P[KT][KT] = pkk
        P[C][C] = pcc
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
        self._inn_mean, self._inn_t_us = 0.0, None
        # times on the sample clock: a reset may come with a new clock (PX4 rebooted)
        self._reref_until_us = self._reref_from_us = self._model_blocked_until_us = -(1 << 62)
        self._relearn_since = None
        self._thrust.clear()
        self.thrust_lag = 0.0
        self._lock_seen = False
        self._id_since = None
        self._gain_off_since = None
        self.strapdown.reset(z, P[Z][Z], P[VZ][VZ])

    def _new_fit(self) -> IdentFit:
        p = self.p
        return IdentFit(p.thrust_gain_init_m_s2, p.thrust_id_gain_sigma_m_s2, p.drag_coeff_1_s, p.drag_sigma_1_s)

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
        c = x[C]
        c33 = cph * cth
        self._c33 = c33
        # the lagged thrust (motors), from the command in effect thrust_delay_s ago (kept also with
        # the model off: it tells the take-off)
        cmd = self._thrust_at(t_us - int(p.thrust_delay_s * 1e6))
        lag0 = self.thrust_lag
        if cmd is not None:
            a = dt / p.thrust_tau_s
            self.thrust_lag += (a if a < 1.0 else 1.0) * (cmd - self.thrust_lag)
        if self.ground_lock:
            self._lock_seen = True
            if self.armed and self.thrust_lag >= p.thrust_min_model:
                self.ground_lock = False  # taking off: checked on every step, not only when PX4's status comes
        lag = self.thrust_lag
        sd_vz0 = self.strapdown.vz
        if p.thrust_id:
            # the strapdown channel runs from the ground on (pinned there as the filter is, corrected
            # by the altimeter as it is): when the identification opens, its speed is the climb's
            sd = self.strapdown
            if self.ground_lock or self.at_rest or self.mode == "accel":
                # the accelerometer's bias as the ground (or the altimeter alone) tells it; in thrust
                # mode the filter's b_az answers to the thrust model (a wrong k_T moves it), which
                # the strapdown channel and the fit must owe nothing to
                self._fit_b = x[BA]
            sd.predict(dt, sph * cth * ay - sth * ax + c33 * (az - self._fit_b) + g,
                       (p.clip_accel_noise_m_s2_rt_hz ** 2 * dt + sd.vz * sd.vz) if clipped else 0.0)
            if self.ground_lock:
                sd.reset(x[Z], P[Z][Z], p.ground_vz_meas_m_s ** 2)
            elif self.at_rest:
                sd.vz = 0.0
                sd.P[0][1] = sd.P[1][0] = 0.0
                sd.P[1][1] = p.ground_vz_meas_m_s ** 2
        if self.id_open_us is not None and self._lock_seen and x[Z] >= -p.thrust_id_height_m and P[C][C] > 0.0:
            # near the take-off ground (landing, or on it) the drag is no consider parameter: at
            # landing speeds its term is small, and its correlations (a steady descent's speed
            # unsure by the drag's share of it) widen the altimeter's gate, which alone tells a
            # touchdown the accelerometer did not show (a speed error): found seconds later, the
            # estimate sank 0.8 m into the ground. Above it again, the fit gives it back
            self._set_drag_variance(0.0)
        if self.id_open_us is not None:
            # the sample is the specific force averaged over the step: the fit's regressors are the
            # step's means too (the lagged thrust and the strapdown speed at its middle; their ends
            # lead the sample by dt/2, which the drag, the regressor that lags the thrust, took up)
            vz_mid = 0.5 * (sd_vz0 + self.strapdown.vz)
            self._fit_drag(t_us, dt, az, 0.5 * (lag0 + lag), w_body + (vz_mid - x[VZ]) / (c33 if c33 > 0.3 else 0.3),
                           cmd is not None and not clipped and not self.ground_lock and not self.at_rest)
            c = x[C]
        resid = az - x[BA] + x[KT] * lag + c * w_body  # accelerometer minus thrust model
        lp = dt / p.thrust_residual_tau_s
        self._resid_lp += (lp if lp < 1.0 else 1.0) * (resid - self._resid_lp)
        # below this the commands do not drive the vehicle (idle, on the ground); once identified,
        # relative to the hover thrust (a powerful vehicle descends on less than 0.2)
        lag_min = p.thrust_min_model
        if self.id_open_us is not None and x[KT] > 0.0:
            lag_min = min(lag_min, p.thrust_min_model_hover_share * g / x[KT])
        usable = (p.thrust_model and cmd is not None and not clipped and not self.ground_lock and not self.at_rest
                  and lag >= lag_min and t_us >= self._model_blocked_until_us)
        gate2 = p.thrust_gate_m_s2 * p.thrust_gate_m_s2
        if self.id_open_us is not None:  # identifying: plus what the gain and the drag are unsure of
            gate2 += lag * lag * P[KT][KT] + w_body * w_body * P[C][C]
        model = usable and self._resid_lp * self._resid_lp < gate2
        if usable and p.thrust_id and self.id_open_us is None and self._open_identification(t_us, x[Z], resid, model):
            model = True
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
            f_c = -x[VZ] * dt  # d vz / d c
            f_b = 0.0
            q_vz = p.thrust_model_noise_m_s2_rt_hz ** 2 * dt
        else:
            acc = sph * cth * ay - sth * ax + c33 * (az - x[BA]) + g
            f11 = 1.0
            f_k = f_c = 0.0
            f_b = -c33 * dt  # d vz / d b_az
            q_vz = (p.accel_noise_m_s2_rt_hz ** 2 + (p.clip_accel_noise_m_s2_rt_hz ** 2 if clipped else 0.0)
                    + p.attitude_consider_tau_s * att_var_vz) * dt
            if clipped:  # a clipped sample lost part of its velocity change (a hard touchdown)
                q_vz += x[VZ] * x[VZ]
        x[Z] += x[VZ] * dt
        x[VZ] += acc * dt
        # P = F P F^T + Q with F = I except row Z: [1, dt, ...], row VZ: [0, f11, f_b, f_k, 0, 0, f_c]
        pz, pv = P[Z], P[VZ]
        rz = [a + dt * b for a, b in zip(pz, pv, strict=True)]
        if model:  # f_b = 0
            rv = [f11 * b + f_k * k + f_c * d for b, k, d in zip(pv, P[KT], P[C], strict=True)]
        else:  # f11 = 1, f_k = f_c = 0
            rv = [b + f_b * a for b, a in zip(pv, P[BA], strict=True)]
        P[Z] = rz
        P[VZ] = rv
        for j in range(2, N):
            row = P[j]
            row[Z] = rz[j]
            row[VZ] = rv[j]
        pzz = rz[Z] + dt * rz[VZ]
        pzv = f11 * rz[VZ] + f_b * rz[BA] + f_k * rz[KT] + f_c * rz[C]
        pvv = f11 * rv[VZ] + f_b * rv[BA] + f_k * rv[KT] + f_c * rv[C]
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
            if self.id_open_us is not None:
                h[C] = -w_body
            _sym_update(P, x, h, resid, p.accel_z_meas_m_s2 ** 2)
        if self.ground_lock:
            _sym_update(P, x, {Z: 1.0}, -x[Z], p.ground_z_meas_m ** 2)
        if self.ground_lock or self.at_rest:
            _sym_update(P, x, {VZ: 1.0}, -x[VZ], p.ground_vz_meas_m_s ** 2)

    def _open_identification(self, t_us: int, z: float, resid: float, model: bool) -> bool:
        """Identification in flight begins once the vehicle is airborne on our commands: the drag's
        fit starts (the model's drag stays the configured one, no consider variance, until the fit
        knows it: its prior's variance as a consider parameter slowed k_T's learning in the climb
        and held it off), and k_T, unless the model already explains the accelerometer, starts
        from the gain the accelerometer implies (with what the drag's prior leaves unknown of it;
        correlations dropped). Airborne: thrust_id_height_m above the
        take-off ground (z is the height above it); a filter that never saw that ground (started
        in flight): once the implied gain held steady over thrust_id_window_s (its two halves
        within thrust_relearn_spread_m_s2: not a spin-up on the ground, not commands that do not
        drive the vehicle). True when the model may be used from this step on."""
        p = self.p
        x, P = self.x, self.P
        lag = self.thrust_lag
        implied = x[KT] - self._resid_lp / lag
        if self._lock_seen:
            if z >= -p.thrust_id_height_m:
                return False
        else:
            if self._id_since is None:
                self._id_since = t_us
                self._id_sums = [0.0, 0.0, 0.0, 0.0]
            sums = self._id_sums
            half = 0 if t_us - self._id_since < p.thrust_id_window_s * 5e5 else 2
            sums[half] += x[KT] - resid / lag
            sums[half + 1] += 1.0
            if t_us - self._id_since < p.thrust_id_window_s * 1e6:
                return False
            self._id_since = None
            if sums[1] < 10 or sums[3] < 10:
                return False
            first, second = sums[0] / sums[1], sums[2] / sums[3]
            if abs(first - second) > p.thrust_relearn_spread_m_s2:
                return False
            implied = second
        self.id_open_us = t_us
        if model or not p.thrust_gain_min_m_s2 <= implied <= p.thrust_gain_max_m_s2:
            return model
        self.thrust_gain_identified += 1
        x[KT] = implied
        for j in range(N):
            P[KT][j] = P[j][KT] = 0.0
        # the residual's own spread, and the drag's prior times the climb speed
        w = x[VZ] / (self._c33 if self._c33 > 0.3 else 0.3)
        P[KT][KT] = (p.accel_z_meas_m_s2 ** 2 * p.thrust_residual_tau_s + p.drag_sigma_1_s ** 2 * w * w) / (lag * lag)
        self._resid_lp = 0.0
        self._model_ok_since = None
        return True

    def _fit_drag(self, t_us: int, dt: float, az: float, lag: float, w_sd: float, ours: bool) -> None:
        """The drag's fit: airborne on our commands, well above the take-off ground, the
        accelerometer sample into it (``w_sd``: the body z velocity by the strapdown channel);
        the model's drag becomes the fit's once known to drag_known_sigma_1_s (its consider
        variance the fit's, at least drag_consider_share of it)."""
        p = self.p
        x = self.x
        if not ours or lag < p.thrust_min_model * 0.5 or (self._lock_seen and x[Z] >= -p.thrust_id_height_m):
            return  # not our commands flying the vehicle, or near the ground (a touchdown)
        fit = self.fit
        y = -(az - self._fit_b)
        r = p.accel_z_meas_m_s2 ** 2
        if dt > 0.0:  # the regressor's (colored) error, as white noise on the sample
            cf = fit.x[1]
            r += 2.0 * p.thrust_id_speed_corr_s * cf * cf * self.strapdown.P[1][1] / dt
        inn, s = fit.innovation(lag, w_sd, y, r)
        lp = dt / p.thrust_residual_tau_s
        fit.inn_lp += (lp if lp < 1.0 else 1.0) * (inn - fit.inn_lp)
        # a residual the fit does not expect (the ground holding the vehicle, PX4 flying by itself):
        # not the thrust model; out of the gate for thrust_id_reopen_s, the fit starts again
        if fit.inn_lp * fit.inn_lp > p.thrust_gate_m_s2 ** 2 + (s - r):
            if fit.out_since_us is None:
                fit.out_since_us = t_us
            elif t_us - fit.out_since_us > p.thrust_id_reopen_s * 1e6:
                self.fit = self._new_fit()
                self.fit_restarts += 1
            return
        fit.out_since_us = None
        fit.update(t_us, dt, lag, w_sd, y, r, p.thrust_gain_rw_m_s3_rt_hz ** 2, p.drag_rw_1_s2_rt_hz ** 2)
        c = min(max(fit.x[1], 0.0), p.drag_max_1_s)
        fit.x[1] = c
        if fit.P[1][1] <= p.drag_known_sigma_1_s ** 2:
            self._check_gain_against_fit(t_us, lag, first=not self._drag_handed)
            self._drag_handed = True
            # the model flies its own k_T: the drag it takes is the fit's given that gain (the fit's
            # k_T and c are correlated, a climb's thrust error went into both: light and powerful,
            # the fit's 50.5 and 1.84 where the vehicle has 49.3 and 1.67, the model's k_T 49.3)
            pcc = fit.P[1][1]
            if fit.P[0][0] > 0.0:
                a = fit.P[1][0] / fit.P[0][0]
                c = min(max(c + a * (x[KT] - fit.x[0]), 0.0), p.drag_max_1_s)
                pcc = fit.P[1][1] - a * fit.P[1][0]
            x[C] = c
            self._set_drag_variance(max(pcc, (p.drag_consider_share * c) ** 2))

    def _check_gain_against_fit(self, t_us: int, lag: float, first: bool = False) -> None:
        """The model's k_T was learnt with the drag the model had then (before the fit knew it: the
        configured one, fixed): a climb's drag error went into k_T, and confidently (light, high
        drag: 18.2 +- 0.03 where the vehicle has 20, its residual 0.8 m/s^2, inside the gate, so it
        was never relearnt and the hold drifted 0.5 m for 30 s). The fit's gain owes nothing to the
        model: k_T apart from it by more than thrust_id_gain_gate_sigma of both for
        thrust_id_reopen_s in the model takes the fit's (its variance, correlations dropped); when
        the fit first hands the model its drag, at once (the k_T learnt with the configured one). Out of
        the model the accelerometer's relearn (_relearn_thrust_gain) goes first: the fit's after
        thrust_relearn_s more (a residual at the gate's edge, in and out of it, restarts the relearn
        for ever: a heavy vehicle with little drag flew 30 s on the accelerometer)."""
        p = self.p
        x, P, fit = self.x, self.P, self.fit
        d = x[KT] - fit.x[0]
        if not p.thrust_gain_min_m_s2 <= fit.x[0] <= p.thrust_gain_max_m_s2:
            self._gain_off_since = None
            return
        pf = fit.P[0][0] + (p.thrust_id_gain_floor_share * fit.x[0]) ** 2
        if pf * p.thrust_id_gain_better ** 2 > P[KT][KT]:
            # the model's k_T is the better known: taken unless the two disagree (the first time,
            # the model's k_T was learnt with the configured drag, its variance as if that were
            # right: taken however close, heavy and weak 14.5 +- 0.06 where the vehicle has 13.8,
            # the fit 14.1 +- 0.2)
            if not first and d * d <= p.thrust_id_gain_gate_sigma ** 2 * (P[KT][KT] + pf):
                self._gain_off_since = None
                return
            if self._gain_off_since is None and not first:
                self._gain_off_since = t_us
                return
            wait_s = 0.0 if first else (p.thrust_id_reopen_s
                                        + (0.0 if self.mode == "thrust" else p.thrust_relearn_s))
            if self._gain_off_since is not None and t_us - self._gain_off_since < wait_s * 1e6:
                return
        # else the fit knows the gain thrust_id_gain_better times better (sigma) than the model (k_T
        # reset from the gain the accelerometer implied when the identification opened, in the
        # take-off's climb, where the configured drag's error times the climb speed is in it:
        # 78 +- 12 where a T/W-5 vehicle has 49, the model out of the gate for 7 s)
        self._gain_off_since = None
        if d * d <= pf:
            return
        self.thrust_gain_identified += 1
        self._resid_lp -= d * lag  # the residual as the new gain has it
        x[KT] = fit.x[0]
        for j in range(N):
            P[KT][j] = P[j][KT] = 0.0
        P[KT][KT] = pf

    def _set_drag_variance(self, pcc: float) -> None:
        """The consider variance of the drag becomes ``pcc``, its correlations with the states scaled
        with its sigma (a new P_cc under the old cross-covariances is no covariance: the filter
        diverged on it, k_T's variance going negative)."""
        P = self.P
        old = P[C][C]
        a = math.sqrt(pcc / old) if old > 0.0 else 0.0
        for j in range(N):
            if j != C:
                v = P[C][j] * a
                P[C][j] = P[j][C] = v
        P[C][C] = pcc

    def hover_thrust_sigma(self) -> float:
        """1 sigma of the model's hover thrust, ``g / k_T``."""
        k = self.x[KT]
        if k <= 0.0:
            return math.inf
        return self.p.gravity_m_s2 * math.sqrt(max(self.P[KT][KT], 0.0)) / (k * k)

    def identity(self) -> VerticalIdentity:
        """The vehicle as identified in flight: the hover thrust ``g / k_T`` (the model's gain:
        level and still, the drag does nothing and the accelerometer's bias is not in the
        dynamics), k_T, the thrust-to-weight ratio at full collective (``k_T / g``), the vertical
        drag (NaN until climbs and descents have told it: its sigma half its prior's), the
        motors' lag (the assumed ``thrust_tau_s``: a lag of 50 ms is not seen in the hover's
        data) and ``converged`` (the hover thrust known to ``hover_converged_sigma``). All NaN
        until the vehicle has flown on the model."""
        p = self.p
        if not p.thrust_model or self.model_steps == 0:
            return VerticalIdentity(motor_tau_s=p.thrust_tau_s)
        k = self.x[KT]
        g = p.gravity_m_s2
        drag_known = self.id_open_us is not None and self.fit.P[1][1] <= p.drag_known_sigma_1_s ** 2
        return VerticalIdentity(hover_thrust=g / k, thrust_gain_m_s2=k, motor_tau_s=p.thrust_tau_s,
                                drag_z_1_s=self.fit.x[1] if drag_known else math.nan, thrust_to_weight=k / g,
                                converged=bool(self.hover_thrust_sigma() <= p.hover_converged_sigma))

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
        if abs(first - second) > p.thrust_relearn_spread_m_s2 or not (p.thrust_gain_min_m_s2 <= k
                                                                       <= p.thrust_gain_max_m_s2):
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
            acc = p.gravity_m_s2 - self._c33 * x[KT] * self.thrust_lag - x[C] * x[VZ]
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
        lat = min(max(latency_s + p.alt_latency_s, 0.0), p.max_latency_s)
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
            self._inn_mean, self._inn_t_us = 0.0, None  # the gate judges this one: restart the mean after it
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
                    x[VZ] += drift
                    self._speed_error(t_us)
                else:
                    P[VZ][VZ] = max(P[VZ][VZ], p.init_vz_sigma_m_s ** 2, y * y / (T * T))
                for j in range(N):
                    for i in (Z, VZ):
                        if j != i:
                            P[i][j] = P[j][i] = 0.0
                _sym_update(P, x, h, y, p.alt_meas_m ** 2)
                self._strapdown_altimeter(z_meas, lat, reopen=True)
                return True, True
            return False, True
        self._alt_gated_since = None
        reopen = False
        if self.mode == "thrust" and not self.ground_lock:
            dt_s = max(t_us - self._inn_t_us, 0) * 1e-6 if self._inn_t_us is not None else 0.0
            if self._inn_t_us is None:
                a, self._inn_var = 0.0, s
            else:
                # at most half of a sample's weight: a mean of one sample has no spread to judge by
                a = min(0.5, dt_s / p.alt_bias_tau_s)
            self._inn_mean += a * (y - self._inn_mean)
            self._inn_var += a * ((y - self._inn_mean) ** 2 - self._inn_var)
            self._inn_t_us = t_us
            spread = p.alt_bias_sigmas * math.sqrt(self._inn_var * a / (2.0 - a)) if a > 0.0 else math.inf
            mean = self._inn_mean
            if abs(mean) > max(p.alt_bias_max_m, spread):  # the model's speed is wrong: leave it
                # each fused sample moved the height k_z * mean back while the model's speed
                # moved it the other way over the interval: that speed error, and the height's
                # lag, out at once (the reopened altimeter would ring them out over a second)
                k_z = (P[Z][Z] - lat * P[Z][VZ] + P[Z][BB]) / s
                x[VZ] += k_z * mean / max(dt_s, 0.02)
                x[Z] += mean
                y = z_meas - (x[Z] - lat * x[VZ] + x[BB])
                self._speed_error(t_us)
                for j in range(N):
                    if j != VZ:
                        P[VZ][j] = P[j][VZ] = 0.0
                reopen = True
        else:
            self._inn_mean, self._inn_t_us = 0.0, None
        _sym_update(P, x, h, y, p.alt_meas_m ** 2)
        self._strapdown_altimeter(z_meas, lat, reopen=reopen)
        return True, False

    def _speed_error(self, t_us: int) -> None:
        """The thrust model's speed is wrong (a touchdown the accelerometer did not show): the
        speed reopened, the model left for thrust_holdoff_s."""
        p = self.p
        self.speed_errors += 1
        self.P[VZ][VZ] = max(self.P[VZ][VZ], p.init_vz_sigma_m_s ** 2)
        self._model_blocked_until_us = t_us + int(p.thrust_holdoff_s * 1e6)
        self._model_ok_since = None
        self.mode = "accel"
        self._inn_mean, self._inn_t_us = 0.0, None

    def _strapdown_altimeter(self, z_meas: float, lat: float, reopen: bool) -> None:
        """The altimeter sample the filter fused, into the strapdown channel (through the filter's
        offset ``b_alt``); ``reopen``: the filter reopened its height and speed for it (a speed
        error), so does the strapdown channel. Out of its own gate: not fused."""
        p = self.p
        if not p.thrust_id or self.ground_lock:
            return
        sd = self.strapdown
        y = z_meas - (sd.z - lat * sd.vz + self.x[BB])
        if reopen:
            sd.P[0][0] += y * y
            sd.P[1][1] = max(sd.P[1][1], p.init_vz_sigma_m_s ** 2)
            sd.P[0][1] = sd.P[1][0] = 0.0
        Ps = sd.P
        r = p.alt_meas_m ** 2 + self.P[BB][BB]
        s = Ps[0][0] - 2.0 * lat * Ps[0][1] + lat * lat * Ps[1][1] + r
        if y * y > p.gate_sigma ** 2 * s:
            return
        sd.fuse(y, -lat, r)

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
        s = (x[0] + x[1] + x[2] + x[3] + x[4] + x[5] + x[6] + P[0][0] + P[1][1] + P[2][2] + P[3][3] + P[4][4]
             + P[5][5] + P[6][6])
        return s - s == 0.0

    def covariance_upper(self) -> tuple[float, ...]:
        """The six public states' covariance, upper triangle row-major (the drag's is in P)."""
        P = self.P
        return tuple(P[i][j] for i in range(N_PUBLIC) for j in range(i, N_PUBLIC))

    def load(self, x: list[float], upper: list[float] | tuple[float, ...]) -> None:
        """The six public states and their covariance; the drag keeps its value and variance
        (uncorrelated with them)."""
        pcc = self.P[C][C]
        self.x = [*(float(v) for v in x), self.x[C]]
        P = [[0.0] * N for _ in range(N)]
        k = 0
        for i in range(N_PUBLIC):
            for j in range(i, N_PUBLIC):
                P[i][j] = P[j][i] = float(upper[k])
                k += 1
        P[C][C] = pcc
        self.P = P
