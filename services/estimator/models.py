"""Parameters, state layouts and status flags of the estimator's two models (pure, no I/O).

Models
------
``seed``
    The original design's filter exactly: state
    ``[roll, pitch, yaw_rate, z, vz]``; roll/pitch integrate the gyro, yaw rate and vz
    are propagated as in the original code (``vz += (a_z + g) * accel_dt``, FRD: at rest
    ``a_z ~ -g``), ``z += vz * accel_dt``; accelerometer update ``a_x = g sin(theta)``,
    ``a_y = -g sin(phi)`` with ``H_acc``; yaw-rate update from gyro z; altimeter update
    ``z_meas = z``; standard Kalman equations with ``P = (I - K H) P``. No gating.
``default``
    The seed with its weaknesses fixed. State ``[roll, pitch, yaw_rate, z, vz, accel_bias_z,
    gyro_bias_x, gyro_bias_y, body_vel_x, body_vel_y, accel_bias_x, accel_bias_y]``.

    - Attitude: Euler-angle kinematics with bias-corrected body rates (gyro x/y bias states).
    - Accelerometer: not "specific force = gravity direction" (the seed's hover assumption,
      wrong for seconds after every tilt change of a multirotor, whose thrust stays on body z),
      but the multirotor drag model: ``f_x = -c u + b_ax``, ``f_y = -c v + b_ay`` with the body
      (air-relative) velocity ``u, v`` driven by gravity, ``du/dt = -g sin(theta) - c u -
      (q w - r v)``, ``dv/dt = g sin(phi) cos(theta) - c v - (r u - p w)``. Roll and pitch are
      observed through that dynamics, during manoeuvres as well; in steady flight it reduces to
      the seed's gravity-direction update. ``c`` = linear drag / mass (``drag_coeff_1_s``); a wrong ``c``
      changes the transients only, never the steady state. The accelerometer x/y biases are
      unobservable here (indistinguishable from a tilt without horizontal aiding); as states
      they keep the attitude covariance honest.
    - Vertical: acceleration from the specific force rotated by the estimated roll and pitch
      minus the accel z-bias state (not raw accel z + g); roll/pitch uncertainty mapped into the
      vz process noise.
    - Joseph-form updates; chi-square gate per scalar innovation with counters, and a forced,
      counted re-acceptance (covariance widened) after a long gated streak so a gate can never
      lock the filter out (for the altimeter the whole vertical block is reopened: z, vz and
      the bias, from the size of the innovation and the time gated); the altimeter variance
      adapts upwards to the innovations actually seen (a scale >= 1, exponential average), so
      the gate stays relative to the real noise; the accelerometer update is de-weighted as
      |f| leaves g and skipped when far from it or when clipping is flagged (or |f| is at the
      IMU's range); a clipped sample opens vz up by its own magnitude (touchdown impulse);
      altimeter resets (reset counter change) re-referenced without a jump; altimeter latency
      compensated with vz.

Both models: IMU gaps (lost samples) grow the covariance over the missing time before the dt
check (the bridge's dt after a loss is the gap itself); longer than ``max_gap_s``, or PX4's clock
restarting (a reboot), re-initialise the filter. Samples lost after the bridge (a lossy link to the
estimator: the sample's dt is still one period) within ``max_dt_s`` are bridged: the time since the
filter's previous sample is propagated at the rates of the one after them (``imu_short_gaps``).

Noise is given as continuous-time densities; the discrete process noise of a step is
``Q = density**2 * dt`` with the gyro dt for the attitude/yaw-rate rows and the accelerometer dt
for the vertical rows (the original design only says Q is "tuned empirically"; this form keeps a
missing or late sample honest).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from services.estimator.horizontal import HorizontalParams
from services.estimator.vertical import VerticalParams
from services.px4.clock import REBOOT_JUMP_US

MODELS = ("seed", "default")

SEED_STATES = ("roll_rad", "pitch_rad", "yaw_rate_rad_s", "z_ned_m", "vz_ned_m_s")
DEFAULT_STATES = (*SEED_STATES, "accel_bias_z_m_s2", "gyro_bias_x_rad_s", "gyro_bias_y_rad_s",
                  "body_vel_x_m_s", "body_vel_y_m_s", "accel_bias_x_m_s2", "accel_bias_y_m_s2",
                  "thrust_gain_m_s2", "alt_offset_m", "gps_offset_m")

# --- status flags returned by Ekf.imu() / Ekf.altimeter() (bit mask) -------------------------
OK = 0
NOT_INITIALISED = 1 << 0  # sample buffered for initialisation, no estimate yet
REJECT_NON_FINITE = 1 << 1  # NaN / inf in the sample: dropped
REJECT_RANGE = 1 << 2  # physically impossible magnitude: dropped
REJECT_ORDER = 1 << 3  # t_us not after the previous accepted sample (stale or duplicate): dropped
DT_INVALID = 1 << 4  # accel or gyro dt <= 0 or > max_dt_s: not propagated
GAP = 1 << 5  # time since the previous IMU sample > max_dt_s (missing samples)
ACCEL_SKIPPED = 1 << 6  # accel attitude update skipped (|f| far from g, or clipping)
ACCEL_GATED = 1 << 7  # accel innovation failed the chi-square gate
YAW_GATED = 1 << 8
ALT_FUSED = 1 << 9
ALT_GATED = 1 << 10
ALT_RESET = 1 << 11  # altimeter reset counter changed (or just had): re-referenced, not fused
FORCED = 1 << 12  # a measurement was accepted after a long gated streak (covariance inflated)
INITIALISED_NOW = 1 << 13
DIVERGED = 1 << 14  # non-finite state/covariance after a step: filter re-initialises
GYRO_CLIPPED = 1 << 15  # gyro clipping flagged: yaw-rate update skipped

REJECTED = REJECT_NON_FINITE | REJECT_RANGE | REJECT_ORDER

FLAG_NAMES = {
    NOT_INITIALISED: "not_initialised", REJECT_NON_FINITE: "non_finite", REJECT_RANGE: "out_of_range",
    REJECT_ORDER: "out_of_order", DT_INVALID: "dt_invalid", GAP: "gap", ACCEL_SKIPPED: "accel_skipped",
    ACCEL_GATED: "accel_gated", YAW_GATED: "yaw_gated", ALT_FUSED: "alt_fused", ALT_GATED: "alt_gated",
    ALT_RESET: "alt_reset", FORCED: "forced", INITIALISED_NOW: "initialised_now", DIVERGED: "diverged",
    GYRO_CLIPPED: "gyro_clipped",
}


def flag_names(flags: int) -> list[str]:
    return [name for bit, name in FLAG_NAMES.items() if flags & bit]


@dataclass(frozen=True)
class EkfParams:
    """Every tunable of the filter, units in the names. ``rt_hz`` = per sqrt(Hz)."""

    gravity_m_s2: float = 9.80665
    # --- process noise densities (Q = density^2 * dt) ---
    gyro_noise_rad_s_rt_hz: float = 2.5e-4  # attitude random walk from gyro white noise
    yaw_rate_rw_rad_s2_rt_hz: float = 0.5  # how fast the yaw rate may change
    accel_noise_m_s2_rt_hz: float = 0.004  # vz random walk (accel white noise + unmodelled)
    z_noise_m_rt_hz: float = 0.0005  # small extra random walk on z
    accel_bias_rw_m_s3_rt_hz: float = 0.002  # default: accel bias random walk (x, y, z)
    gyro_bias_rw_rad_s2_rt_hz: float = 2e-4  # default: gyro x/y bias random walk
    # default: body (air-relative) velocity random walk (gusts, drag-model error)
    body_vel_noise_m_s2_rt_hz: float = 0.02
    # default: linear drag / mass (1/s): horizontal specific force f_xy = -c * v_body_xy
    # (PX4 SIH: SIH_KDV 1.0 N/(m/s) on 1 kg)
    drag_coeff_1_s: float = 1.0
    # default: attitude uncertainty mapped into the vertical acceleration, as a correlated
    # input error of this correlation time (s) (0 disables)
    attitude_consider_tau_s: float = 1.0
    # default: a clipped accelerometer sample (flagged, or |f| >= 0.98 accel_range_m_s2) has lost an
    # unknown part of its velocity change (a hard touchdown: up to the whole vertical speed). The
    # vz variance of that step grows by this density^2 * dt plus vz^2, so the altimeter takes over
    clip_accel_noise_m_s2_rt_hz: float = 2.0
    accel_range_m_s2: float = 16 * 9.80665  # the IMU's range (HIGHRES_IMU has no clip flag); 0: flags only
    # --- measurement noise (standard deviations) ---
    # accelerometer update noise per axis: default, around the drag model f_xy = -c v_body; the
    # seed's hover model (f = gravity direction) needs room for manoeuvre accelerations (see
    # MODEL_DEFAULTS)
    accel_meas_m_s2: float = 0.1
    gyro_z_meas_rad_s: float = 0.004  # yaw-rate update
    alt_meas_m: float = 0.01  # altimeter z (PX4 local position; use ~0.1 for the barometer)
    # default model, per axis: the y (roll) axis where it differs from x (PX4 SIH's IMU noise is
    # per axis: gyro (0.14, 0.07, 0.03) rad/s, accel (0.5, 1.7, 1.4) m/s^2 per sample armed)
    gyro_noise_y_rad_s_rt_hz: float = 2.5e-4
    accel_meas_y_m_s2: float = 0.1
    # default model: GPS (GPS_RAW_INT) altitude and north/east velocity noise
    gps_alt_meas_m: float = 0.5
    gps_vel_meas_m_s: float = 0.05
    # default model, vertical channel (vertical.py): the thrust model. The controller's collective
    # thrust command, delayed and lagged like the motors, times a learnt gain drives vz while it
    # explains the accelerometer
    thrust_model: bool = True
    thrust_gain_init_m_s2: float = 19.6  # initial gain: g / hover thrust 0.5
    thrust_tau_s: float = 0.05  # motor time constant (PX4 SIH: SIH_T_TAU)
    thrust_delay_s: float = 0.015
    thrust_model_noise_m_s2_rt_hz: float = 0.01
    thrust_gain_rw_m_s3_rt_hz: float = 0.01
    accel_z_meas_m_s2: float = 1.0  # accelerometer z as a measurement of the thrust model (per sample)
    alt_offset_rw_m_rt_hz: float = 0.0005  # altimeter offset random walk in flight (baro drift)
    # --- initialisation ---
    init_samples: int = 25  # IMU samples averaged for the initial roll/pitch/yaw rate
    init_att_sigma_rad: float = math.radians(3.0)
    init_yaw_rate_sigma_rad_s: float = 0.05
    init_vz_sigma_m_s: float = 0.5
    init_accel_bias_sigma_m_s2: float = 0.1
    init_gyro_bias_sigma_rad_s: float = 0.003
    init_body_vel_sigma_m_s: float = 0.5
    init_accel_bias_xy_sigma_m_s2: float = 0.025  # default: accel x/y bias (unobservable; holds P honest)
    # --- input validation ---
    max_dt_s: float = 0.05  # dt <= 0 or above this: not propagated; IMU gap above this: flagged
    # IMU samples lost (gap > max_dt_s): the covariance grows over the missing time with the noise
    # densities above plus these unknown-motion terms (the rates and accelerations of the lost
    # samples are not known); a gap longer than max_gap_s re-initialises instead
    gap_rate_sigma_rad_s: float = 0.3
    gap_accel_sigma_m_s2: float = 2.0
    max_gap_s: float = 1.0
    # IMU t_us this far behind the last accepted one, on two samples in a row: PX4's clock restarted
    # (reboot; PX4's rule, services/px4/clock.py); counted, the filter re-initialises on the new clock
    clock_reset_s: float = REBOOT_JUMP_US * 1e-6
    max_accel_m_s2: float = 1000.0  # |f| above this is not a measurement
    max_gyro_rad_s: float = 100.0
    max_abs_alt_m: float = 1.0e5
    # --- default model: robustness ---
    gate_chi2_1dof: float = 10.83  # 99.9 %
    gate_timeout_accel_s: float = 5.0  # gated this long in a row: inflate P and accept (counted)
    gate_timeout_yaw_s: float = 0.5
    # the altimeter gated this long in a row: its origin stepped (thrust mode: re-referenced) or the
    # vertical estimate drifted (accel mode: z and vz reopened)
    gate_timeout_alt_s: float = 1.0
    accel_norm_deweight_m_s2: float = 2.0  # R_acc *= 1 + ((|f| - g) / this)^2
    accel_norm_skip_m_s2: float = 5.0  # | |f| - g | above this: no attitude update
    alt_latency_comp: bool = True  # predict the altimeter at its own t_us with vz
    alt_max_latency_s: float = 0.1
    # a latency the altimeter's time stamps do not show, added to theirs (vertical.py alt_latency_s)
    alt_latency_s: float = 0.0
    # --- health ---
    # no altimeter this long (IMU time): unhealthy. Above the holes PX4 SITL's stream shows (0.5 s
    # must be ridden through; the thrust model and the accelerometer carry the height meanwhile)
    alt_timeout_s: float = 1.0
    # --- default model: the horizontal channel (horizontal.py): north/east position, velocity,
    # external acceleration (drag, wind) and an attitude offset per axis, from GPS, the IMU and the
    # drag model (drag_coeff_1_s) ---
    horizontal: bool = True  # run it (False: x/y NaN, as the seed model)
    horiz_vel_noise_m_s2_rt_hz: float = 0.03  # unmodelled horizontal acceleration
    horiz_ext_rw_m_s3_rt_hz: float = 0.03  # external acceleration random walk (drag x wind change), calm air
    # ... its variance scaled by up to this in gusty air, from the GPS velocity's NIS over this many fixes
    horiz_ext_rw_max_scale: float = 100.0
    horiz_ext_rw_adapt_fixes: float = 5.0
    horiz_offset_rw_m_s3_rt_hz: float = 0.05  # attitude offset random walk (the EKF's tilt error)
    # the accelerometer's body x/y as a measurement of the drag: error density per axis at the drag's
    # time scales, ~3x the white noise's (PX4 SIH: 0.5 / 1.7 m/s^2 per raw sample at 250 Hz, i.e.
    # 0.032 / 0.107), for PX4's HIGHRES_IMU minus EKF2's wandering accelerometer bias estimate
    # (horizontal.py), averaged over this many IMU samples
    horiz_accel_noise_m_s2_rt_hz: float = 0.1
    horiz_accel_noise_y_m_s2_rt_hz: float = 0.3
    horiz_accel_fuse_samples: int = 5
    horiz_accel_reopen_chi2: float = 25.0  # a drag step (out of this gate) reopens the external acceleration
    horiz_ext_step_tau_s: float = 0.2  # ... judged on the accelerometer's innovation low-passed over this
    # GPS horizontal noise (PX4 SIH: 0.2 m, velocity 0.06 / 0.077 m/s north / east, white); the
    # receiver's reported accuracy times horiz_gps_acc_scale when larger (SIH reports 0.9 m, 0.4 m/s)
    horiz_gps_pos_meas_m: float = 0.2
    horiz_gps_vel_meas_n_m_s: float = 0.06
    horiz_gps_vel_meas_e_m_s: float = 0.077
    horiz_gps_acc_scale: float = 0.2
    horiz_gps_max_h_acc_m: float = 10.0  # a fix reporting worse: not fused ("inaccurate")
    horiz_gps_min_fix_type: int = 3  # GPS_FIX_TYPE (3: 3D)
    horiz_gps_max_latency_s: float = 0.2
    horiz_gate_chi2_2dof: float = 13.82  # 99.9 %, position pair and velocity pair
    horiz_gps_reset_s: float = 3.0  # position gated this long in a row: re-anchored on GPS (gps_resets)
    horiz_gps_vel_reopen_s: float = 0.5  # velocity gated this long in a row: its variance reopened, fused
    # valid while the position's std (2-D) is below this and the last fused fix is at most this old
    horiz_valid_pos_std_m: float = 2.0
    horiz_max_coast_s: float = 15.0
    horiz_init_ext_sigma_m_s2: float = 1.0
    horiz_init_offset_sigma_m_s2: float = 0.3
    horiz_rest_vel_meas_m_s: float = 0.02  # at rest on the ground: velocity 0
    # the heading's error seen as velocity noise while accelerating, (sigma |a|)^2 tau
    horiz_heading_sigma_rad: float = 0.1
    horiz_heading_tau_s: float = 1.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool):
                continue
            if isinstance(v, int | float):
                if not math.isfinite(v):
                    raise ValueError(f"estimator parameter {f.name} must be finite, got {v!r}")
                if v < 0:
                    raise ValueError(f"estimator parameter {f.name} must be >= 0, got {v!r}")
        for name in ("gravity_m_s2", "accel_meas_m_s2", "gyro_z_meas_rad_s", "alt_meas_m", "max_dt_s",
                     "accel_meas_y_m_s2", "gps_alt_meas_m", "gps_vel_meas_m_s", "thrust_tau_s", "accel_z_meas_m_s2",
                     "init_att_sigma_rad", "init_vz_sigma_m_s", "accel_norm_deweight_m_s2", "drag_coeff_1_s",
                     "init_body_vel_sigma_m_s", "max_gap_s", "clock_reset_s", "horiz_accel_noise_m_s2_rt_hz",
                     "horiz_accel_noise_y_m_s2_rt_hz", "horiz_gps_pos_meas_m", "horiz_gps_vel_meas_n_m_s",
                     "horiz_gps_vel_meas_e_m_s", "horiz_gate_chi2_2dof", "horiz_valid_pos_std_m",
                     "horiz_rest_vel_meas_m_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"estimator parameter {name} must be > 0")
        for name in ("init_samples", "horiz_accel_fuse_samples"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                raise ValueError(f"estimator parameter {name} must be an integer >= 1")
        if int(self.horiz_gps_min_fix_type) != self.horiz_gps_min_fix_type:
            raise ValueError("estimator parameter horiz_gps_min_fix_type must be an integer")

    def replace(self, **kw: object) -> EkfParams:
        return dataclasses.replace(self, **kw)

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))


# Model-specific defaults (a config file or flags override them); the default model's values above
# were tuned on the report's flights (seeds 1-5) and checked on held-out seeds 6-10.
# (seed: swept on the report's flights, seeds 1-5; its Q must also cover the unmodelled gyro bias
# and its R the manoeuvre accelerations, the best RMSE it gets.)
# The default model's values are PX4 SIH's sensors as PX4 streams them (HIGHRES_IMU in flight:
# accel std (0.35, 1.2, 1.0) m/s^2, gyro (0.11, 0.05, 0.02) rad/s at ~230 Hz; barometer 6.5 cm
# white at 10 Hz; GPS 0.5 m vertical, 0.05-0.08 m/s velocity at 8 Hz), tuned on recorded real-PX4
# flights against SIH's ground truth (bench/report_estimator.py --recording).
MODEL_DEFAULTS: dict[str, dict[str, float]] = {
    "seed": {"accel_meas_m_s2": 1.2, "accel_noise_m_s2_rt_hz": 0.05, "gyro_noise_rad_s_rt_hz": 2e-3},
    "default": {
        "gyro_noise_rad_s_rt_hz": 0.0071, "gyro_noise_y_rad_s_rt_hz": 0.0036,
        "accel_meas_m_s2": 0.4, "accel_meas_y_m_s2": 1.3, "accel_noise_m_s2_rt_hz": 0.09,
        "gyro_z_meas_rad_s": 0.03, "body_vel_noise_m_s2_rt_hz": 0.02, "accel_bias_rw_m_s3_rt_hz": 0.04,
        "init_accel_bias_xy_sigma_m_s2": 0.3, "alt_meas_m": 0.065, "init_vz_sigma_m_s": 0.1,
        "gps_vel_meas_m_s": 0.07,
    },
}


def vertical_params(p: EkfParams) -> VerticalParams:
    """The vertical channel's parameters from the filter's (the rest keep VerticalParams' defaults)."""
    return VerticalParams(
        gravity_m_s2=p.gravity_m_s2, accel_noise_m_s2_rt_hz=p.accel_noise_m_s2_rt_hz, z_noise_m_rt_hz=p.z_noise_m_rt_hz,
        accel_bias_rw_m_s3_rt_hz=min(p.accel_bias_rw_m_s3_rt_hz, 0.002), drag_coeff_1_s=p.drag_coeff_1_s,
        attitude_consider_tau_s=p.attitude_consider_tau_s, clip_accel_noise_m_s2_rt_hz=p.clip_accel_noise_m_s2_rt_hz,
        thrust_model=p.thrust_model, thrust_gain_init_m_s2=p.thrust_gain_init_m_s2, thrust_tau_s=p.thrust_tau_s,
        thrust_delay_s=p.thrust_delay_s, thrust_model_noise_m_s2_rt_hz=p.thrust_model_noise_m_s2_rt_hz,
        thrust_gain_rw_m_s3_rt_hz=p.thrust_gain_rw_m_s3_rt_hz, accel_z_meas_m_s2=p.accel_z_meas_m_s2,
        alt_meas_m=p.alt_meas_m, alt_offset_rw_m_rt_hz=p.alt_offset_rw_m_rt_hz, gps_alt_meas_m=p.gps_alt_meas_m,
        init_vz_sigma_m_s=p.init_vz_sigma_m_s, init_accel_bias_sigma_m_s2=p.init_accel_bias_sigma_m_s2,
        gap_accel_sigma_m_s2=p.gap_accel_sigma_m_s2, max_latency_s=p.alt_max_latency_s,
        alt_latency_s=p.alt_latency_s if p.alt_latency_comp else 0.0,
        alt_jump_s=p.gate_timeout_alt_s,
    )


def horizontal_params(p: EkfParams) -> HorizontalParams:
    """The horizontal channel's parameters from the filter's (``horiz_*``, the drag, the max dt)."""
    return HorizontalParams(
        drag_1_s=p.drag_coeff_1_s, vel_noise_m_s2_rt_hz=p.horiz_vel_noise_m_s2_rt_hz,
        ext_rw_m_s3_rt_hz=p.horiz_ext_rw_m_s3_rt_hz, ext_rw_max_scale=p.horiz_ext_rw_max_scale,
        ext_rw_adapt_fixes=p.horiz_ext_rw_adapt_fixes, offset_rw_m_s3_rt_hz=p.horiz_offset_rw_m_s3_rt_hz,
        accel_noise_x_m_s2_rt_hz=p.horiz_accel_noise_m_s2_rt_hz,
        accel_noise_y_m_s2_rt_hz=p.horiz_accel_noise_y_m_s2_rt_hz,
        accel_fuse_samples=int(p.horiz_accel_fuse_samples), accel_reopen_chi2=p.horiz_accel_reopen_chi2,
        ext_step_tau_s=p.horiz_ext_step_tau_s,
        gps_pos_meas_m=p.horiz_gps_pos_meas_m,
        gps_vel_meas_n_m_s=p.horiz_gps_vel_meas_n_m_s, gps_vel_meas_e_m_s=p.horiz_gps_vel_meas_e_m_s,
        gps_acc_scale=p.horiz_gps_acc_scale, gps_max_h_acc_m=p.horiz_gps_max_h_acc_m,
        gps_min_fix_type=int(p.horiz_gps_min_fix_type), gps_max_latency_s=p.horiz_gps_max_latency_s,
        gate_chi2_2dof=p.horiz_gate_chi2_2dof, gps_reset_s=p.horiz_gps_reset_s,
        gps_vel_reopen_s=p.horiz_gps_vel_reopen_s, valid_pos_std_m=p.horiz_valid_pos_std_m,
        max_coast_s=p.horiz_max_coast_s, init_ext_sigma_m_s2=p.horiz_init_ext_sigma_m_s2,
        init_offset_sigma_m_s2=p.horiz_init_offset_sigma_m_s2, rest_vel_meas_m_s=p.horiz_rest_vel_meas_m_s,
        heading_sigma_rad=p.horiz_heading_sigma_rad, heading_tau_s=p.horiz_heading_tau_s, max_dt_s=p.max_dt_s,
    )


def default_params(model: str, **overrides: object) -> EkfParams:
    if model not in MODELS:
        raise ValueError(f"unknown estimator model {model!r} (one of {', '.join(MODELS)})")
    kw: dict[str, object] = dict(MODEL_DEFAULTS[model])
    kw.update(overrides)
    return EkfParams(**kw)  # type: ignore[arg-type]
