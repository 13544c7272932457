"""Every parameter of the sim in one place, with units.

``SimParams`` holds the plant, sensor and controller constants (defaults match PX4's SIH
quadrotor: 1 kg, 5 N per rotor, 0.05 s motor lag, drag 1.0, angular damping 0.025).
``PX4_PARAMS`` are the PX4 parameters the emulated autopilot reads, under PX4's own names and
defaults; they can also be read and set over MAVLink (PARAM_REQUEST_READ / PARAM_SET).

A parameter file (TOML, YAML or JSON) overrides any of them::

    mass_kg = 1.2                 # a SimParams field
    [px4]                         # PX4 parameters by name
    COM_OF_LOSS_T = 0.5
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from services.runtime import settings

G = 9.80665  # m/s^2, standard gravity (PX4's CONSTANTS_ONE_G)

# PX4 parameter name -> (default, MAV_PARAM_TYPE, description with unit).
# MAV_PARAM_TYPE_INT32 = 6, MAV_PARAM_TYPE_REAL32 = 9.
PX4_PARAM_SPECS: dict[str, tuple[float, int, str]] = {
    "COM_OF_LOSS_T": (1.0, 9, "offboard signal timeout, s"),
    "COM_OBL_RC_ACT": (0, 6, "offboard loss action: 0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land, "
                             "5 Hold, 6 Terminate, 7 Disarm (modes needing RC fall back to NAV_RCL_ACT)"),
    "NAV_RCL_ACT": (2, 6, "RC loss action: 0 disabled(Hold), 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm"),
    "COM_DISARM_LAND": (2.0, 9, "auto-disarm delay after landing, s (<=0 disables)"),
    "COM_DISARM_PRFLT": (10.0, 9, "auto-disarm delay when armed but no takeoff, s (<=0 disables)"),
    "MAV_FWDEXTSP": (1, 6, "accept external setpoints over MAVLink (1) or ignore them (0)"),
    "COM_RC_IN_MODE": (4, 6, "RC input mode (4: none; the sim has no RC)"),
    "MPC_THR_HOVER": (0.5, 9, "hover thrust, normalised (PX4's hover estimate starts here)"),
    "MPC_XY_P": (0.95, 9, "horizontal position P gain, 1/s"),
    "MPC_Z_P": (1.0, 9, "vertical position P gain, 1/s"),
    "MPC_XY_VEL_P_ACC": (1.8, 9, "horizontal velocity P gain, (m/s^2)/(m/s)"),
    "MPC_XY_VEL_I_ACC": (0.4, 9, "horizontal velocity I gain, (m/s^2)/m"),
    "MPC_XY_VEL_D_ACC": (0.2, 9, "horizontal velocity D gain, (m/s^2)/(m/s^2)"),
    "MPC_Z_VEL_P_ACC": (4.0, 9, "vertical velocity P gain, (m/s^2)/(m/s)"),
    "MPC_Z_VEL_I_ACC": (2.0, 9, "vertical velocity I gain, (m/s^2)/m"),
    "MPC_Z_VEL_D_ACC": (0.0, 9, "vertical velocity D gain"),
    "MPC_XY_VEL_MAX": (12.0, 9, "max horizontal speed, m/s"),
    "MPC_XY_CRUISE": (5.0, 9, "horizontal cruise speed in auto modes, m/s"),
    "MPC_Z_VEL_MAX_UP": (3.0, 9, "max climb rate, m/s"),
    "MPC_Z_VEL_MAX_DN": (1.5, 9, "max descent rate, m/s"),
    "MPC_TILTMAX_AIR": (45.0, 9, "max tilt in position control, deg"),
    "MPC_THR_MIN": (0.12, 9, "min collective thrust in position control, normalised"),
    "MPC_THR_MAX": (1.0, 9, "max collective thrust in position control, normalised"),
    "MPC_MANTHR_MIN": (0.08, 9, "min collective thrust in manual / attitude control, normalised"),
    "MPC_USE_HTE": (1, 6, "use the hover thrust estimate (land detector, position control)"),
    "LNDMC_TRIG_TIME": (1.0, 9, "land detector trigger time, s (each of its three stages takes a third)"),
    "LNDMC_Z_VEL_MAX": (0.25, 9, "land detector: max vertical speed on the ground, m/s (x2.5 once maybe landed)"),
    "LNDMC_XY_VEL_MAX": (1.5, 9, "land detector: max horizontal speed on the ground, m/s"),
    "LNDMC_ROT_MAX": (20.0, 9, "land detector: max roll/pitch rate on the ground, deg/s (x2.5 once maybe landed)"),
    "IMU_GYRO_CUTOFF": (40.0, 9, "gyro low-pass cutoff for the rate controller, Hz"),
    "IMU_DGYRO_CUTOFF": (30.0, 9, "angular acceleration (rate D term) low-pass cutoff, Hz"),
    "MPC_LAND_SPEED": (0.7, 9, "landing descent rate, m/s"),
    "MPC_LAND_ALT1": (10.0, 9, "below this height (m) Land descends at MPC_LAND_SPEED"),
    "MIS_TAKEOFF_ALT": (2.5, 9, "takeoff height, m"),
    "RTL_RETURN_ALT": (60.0, 9, "RTL return height, m (reduced by the cone near home)"),
    "RTL_DESCEND_ALT": (30.0, 9, "RTL loiter height above home before landing, m"),
    "RTL_CONE_ANG": (45.0, 9, "RTL cone half angle, deg (0: always climb to RTL_RETURN_ALT)"),
    "RTL_LAND_DELAY": (0.0, 9, "RTL hover time above home before landing, s"),
    "MC_ROLL_P": (6.5, 9, "attitude P gain, (rad/s)/rad"),
    "MC_PITCH_P": (6.5, 9, "attitude P gain, (rad/s)/rad"),
    "MC_YAW_P": (2.8, 9, "attitude P gain, (rad/s)/rad"),
    "MC_ROLLRATE_P": (0.15, 9, "rate P gain, normalised torque/(rad/s)"),
    "MC_ROLLRATE_I": (0.2, 9, "rate I gain"),
    "MC_ROLLRATE_D": (0.003, 9, "rate D gain"),
    "MC_PITCHRATE_P": (0.15, 9, "rate P gain"),
    "MC_PITCHRATE_I": (0.2, 9, "rate I gain"),
    "MC_PITCHRATE_D": (0.003, 9, "rate D gain"),
    "MC_YAWRATE_P": (0.2, 9, "rate P gain"),
    "MC_YAWRATE_I": (0.1, 9, "rate I gain"),
    "MC_ROLLRATE_MAX": (220.0, 9, "max roll rate setpoint, deg/s"),
    "MC_PITCHRATE_MAX": (220.0, 9, "max pitch rate setpoint, deg/s"),
    "MC_YAWRATE_MAX": (200.0, 9, "max yaw rate setpoint, deg/s"),
    "SYS_AUTOSTART": (10040, 6, "airframe (10040: SIH quadrotor X)"),
    "SIH_LOC_LAT0": (47.397742, 9, "ground origin latitude, deg (GPS and ground truth)"),
    "SIH_LOC_LON0": (8.545594, 9, "ground origin longitude, deg"),
    "SIH_LOC_H0": (489.4, 9, "ground origin altitude AMSL, m (follows home_alt_amsl_m)"),
}


MAV_PARAM_TYPE_INT32 = 6

# physical quantities that must be > 0 / >= 0 (the rest only finite)
_POSITIVE = ("mass_kg", "ixx_kg_m2", "iyy_kg_m2", "izz_kg_m2", "arm_roll_m", "arm_pitch_m", "max_thrust_n",
             "max_yaw_torque_nm", "motor_tau_s", "gravity_m_s2", "gust_tau_s", "accel_range_m_s2", "gyro_range_rad_s",
             "baro_hz", "gps_hz")
_NON_NEGATIVE = ("drag_n_per_m_s", "angular_damping_nm_per_rad_s", "gust_std_m_s", "accel_noise_idle_m_s2",
                 "gyro_noise_idle_rad_s", "accel_bias_rw_m_s2_sqrt_s", "gyro_bias_rw_rad_s_sqrt_s",
                 "accel_bias_init_m_s2", "gyro_bias_init_rad_s", "baro_noise_m", "baro_drift_m_sqrt_s",
                 "baro_wander_std_m", "boot_arming_delay_s")
# per-axis triples (body FRD or NED, as named) whose components must be >= 0
_VEC3 = ("wind_ned_m_s", "pos_err_mean_m", "att_err_mean_rad")  # any sign
_VEC3_NON_NEGATIVE = ("accel_noise_m_s2", "gyro_noise_rad_s", "gps_pos_noise_m", "gps_vel_noise_m_s",
                       "pos_err_std_m", "pos_err_slow_std_m", "vel_err_std_m_s",
                      "att_err_std_rad")
_POSITIVE_TIMES = ("baro_wander_tau_s", "pos_err_tau_s", "pos_err_slow_tau_s", "vel_err_tau_s", "att_err_tau_s")


def _number(name: str, v: Any) -> float:
    """``v`` as a finite float, or ValueError naming the parameter."""
    return settings.coerce(v, float, name, error=ValueError)


def _vec3(name: str, v: Any) -> tuple[float, float, float]:
    """``v`` as 3 finite floats, or ValueError naming the parameter."""
    if isinstance(v, str | bytes) or not hasattr(v, "__len__") or len(v) != 3:
        raise ValueError(f"{name} must be 3 numbers, got {v!r}")
    return tuple(_number(name, x) for x in v)  # type: ignore[return-value]


def default_px4_params() -> dict[str, float]:
    return {k: v[0] for k, v in PX4_PARAM_SPECS.items()}


@dataclass
class SimParams:
    """Plant, sensors and timing (units in the names)."""

    # --- rigid body (PX4 SIH quadrotor defaults) ---
    mass_kg: float = 1.0
    ixx_kg_m2: float = 0.025
    iyy_kg_m2: float = 0.025
    izz_kg_m2: float = 0.030
    arm_roll_m: float = 0.2  # lateral moment arm of each rotor (SIH_L_ROLL)
    arm_pitch_m: float = 0.2  # longitudinal moment arm (SIH_L_PITCH)
    max_thrust_n: float = 5.0  # per rotor at command 1 (linear in command)
    max_yaw_torque_nm: float = 0.1  # per rotor reaction torque at command 1 (SIH_Q_MAX)
    motor_tau_s: float = 0.05  # first-order motor lag
    drag_n_per_m_s: float = 1.0  # linear drag on air-relative velocity (SIH_KDV)
    angular_damping_nm_per_rad_s: float = 0.025  # (SIH_KDW)
    gravity_m_s2: float = G
    # --- wind (NED, m/s) and gusts (first-order Gauss-Markov per axis) ---
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_m_s: float = 0.0
    gust_tau_s: float = 2.0
    # --- IMU (body FRD). PX4 SIH (src/modules/simulation/simulator_sih/sih.cpp,
    # reconstruct_sensors_signals): white noise per axis, one level while the rotors produce thrust
    # and a lower one while they do not, no bias. PX4's IMU integrator (src/lib/sensor/... vehicle_imu,
    # trapezoidal) averages each sample with the one before, so what PX4 streams (HIGHRES_IMU) has
    # 1/sqrt(2) of that noise, correlated between neighbours: the sim does the same. ---
    accel_noise_m_s2: tuple[float, float, float] = (0.5, 1.7, 1.4)  # per axis, rotors thrusting
    gyro_noise_rad_s: tuple[float, float, float] = (0.14, 0.07, 0.03)
    accel_noise_idle_m_s2: float = 0.1  # rotors off (disarmed)
    gyro_noise_idle_rad_s: float = 0.01
    accel_bias_rw_m_s2_sqrt_s: float = 0.0  # bias random walk, (m/s^2)/sqrt(s) (SIH: none)
    gyro_bias_rw_rad_s_sqrt_s: float = 0.0
    accel_bias_init_m_s2: float = 0.0  # std of the initial bias per axis (SIH: none)
    gyro_bias_init_rad_s: float = 0.0
    accel_range_m_s2: float = 16 * G  # clipping limit
    gyro_range_rad_s: float = math.radians(2000.0)
    imu_temperature_c: float = 25.0
    # --- barometer: SIH's sensor_baro_sim (1 Pa white noise, no drift, 20 Hz) as PX4 streams it
    # (measured on PX4 v1.17 SIH, hovering, against HIL_STATE_QUATERNION): pressure_alt in
    # HIGHRES_IMU updated at 10 Hz, white, 5.8 cm, and reading 0.47 % more height change than there
    # is (+1.7 to +2.5 cm from 2 m to 5 m, or ground to 5 m, in 6 real flights) ---
    home_alt_amsl_m: float = 489.4  # SIH_LOC_H0
    baro_hz: float = 10.0
    baro_noise_m: float = 0.058
    baro_scale_error: float = 0.0047  # pressure altitude change / true height change - 1
    baro_drift_m_sqrt_s: float = 0.0  # random walk of the baro offset, m/sqrt(s)
    # ... plus an optional slow wander, first-order Gauss-Markov (off: in the hover PX4 SIH's baro
    # error is white, its 1-s means scatter as white noise's do)
    baro_wander_std_m: float = 0.0
    baro_wander_tau_s: float = 5.0
    # --- GPS: PX4 SIH's sensor_gps_sim at 8 Hz, 3D fix, eph 0.9 m, epv 1.78 m. Its noise as measured
    # on PX4 v1.17 SIH against HIL_STATE_QUATERNION: white (no correlation from fix to fix), per NED axis ---
    gps_hz: float = 8.0
    gps_pos_noise_m: tuple[float, float, float] = (0.2, 0.2, 0.5)
    gps_vel_noise_m_s: tuple[float, float, float] = (0.06, 0.077, 0.158)
    # --- PX4's estimate (LOCAL_POSITION_NED, ATTITUDE): EKF2 on SIH errs by a slowly wandering
    # amount. Modelled per axis as Gauss-Markov processes whose numbers come from real PX4 v1.17
    # SIH flights judged on HIL_STATE_QUATERNION (bench/report_fidelity.py compares them). ---
    pos_err_mean_m: tuple[float, float, float] = (-0.32, 0.15, -0.36)  # EKF2 on SIH: the same sign flight after flight
    pos_err_std_m: tuple[float, float, float] = (0.1, 0.19, 0.28)  # fast part, per NED axis
    pos_err_tau_s: float = 4.5
    pos_err_slow_std_m: tuple[float, float, float] = (0.15, 0.06, 0.22)  # slow part (varies the flight's mean)
    pos_err_slow_tau_s: float = 60.0
    vel_err_std_m_s: tuple[float, float, float] = (0.13, 0.28, 0.18)
    vel_err_tau_s: float = 3.5
    att_err_mean_rad: tuple[float, float, float] = (0.0, 0.018, 0.0)  # roll, pitch, yaw
    att_err_std_rad: tuple[float, float, float] = (0.024, 0.022, 0.1)  # 1.4, 1.3, 6 deg
    att_err_tau_s: float = 5.0
    # --- timing ---
    physics_hz: float = 1000.0
    imu_hz: float = 250.0
    control_hz: float = 250.0  # attitude + rate controller + mixer (PX4 SIH: 250 Hz)
    position_hz: float = 50.0  # position controller and commander
    boot_arming_delay_s: float = 5.0  # "Preflight Fail: heading estimate not stable" window
    # PX4 parameters by name (see PX4_PARAM_SPECS); missing names take PX4's default
    px4: dict[str, float] = field(default_factory=default_px4_params)

    def __post_init__(self) -> None:
        """Coerce and check every value; a bad one raises ValueError naming the parameter."""
        if not isinstance(self.px4, dict):
            raise ValueError("px4 must be a table of PX4 parameter names")
        merged = default_px4_params()
        for k, v in self.px4.items():
            if k not in PX4_PARAM_SPECS:
                raise ValueError(f"unknown PX4 parameter {k!r} (known: {', '.join(sorted(PX4_PARAM_SPECS))})")
            fv = _number(f"PX4 parameter {k}", v)
            if PX4_PARAM_SPECS[k][1] == MAV_PARAM_TYPE_INT32 and fv != int(fv):
                raise ValueError(f"PX4 parameter {k} is an integer, got {v!r}")
            merged[k] = fv
        self.px4 = merged
        for name in (*_VEC3, *_VEC3_NON_NEGATIVE):
            setattr(self, name, _vec3(name, getattr(self, name)))
        for f in dataclasses.fields(self):
            if f.name not in ("px4", *_VEC3, *_VEC3_NON_NEGATIVE):
                setattr(self, f.name, _number(f.name, getattr(self, f.name)))
        for name in _VEC3_NON_NEGATIVE:
            if not all(x >= 0 for x in getattr(self, name)):
                raise ValueError(f"{name} must be 3 numbers >= 0, got {getattr(self, name)!r}")
        for name in _POSITIVE_TIMES:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0 s, got {getattr(self, name)!r}")
        if not -90.0 <= self.px4["SIH_LOC_LAT0"] <= 90.0 or not -180.0 <= self.px4["SIH_LOC_LON0"] <= 180.0:
            raise ValueError(f"SIH_LOC_LAT0/SIH_LOC_LON0 out of range: {self.px4['SIH_LOC_LAT0']}, "
                             f"{self.px4['SIH_LOC_LON0']}")
        self.px4["SIH_LOC_H0"] = self.home_alt_amsl_m  # one home altitude: home_alt_amsl_m
        for name in _POSITIVE:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in _NON_NEGATIVE:
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if not 10.0 <= self.physics_hz <= 10000.0:
            raise ValueError(f"physics_hz {self.physics_hz} must be within 10..10000")
        if not 1.0 <= self.imu_hz <= self.physics_hz:
            raise ValueError(f"imu_hz {self.imu_hz} must be within 1..physics_hz ({self.physics_hz})")
        if not 1.0 <= self.control_hz <= self.physics_hz:
            raise ValueError(f"control_hz {self.control_hz} must be within 1..physics_hz")
        if not 1.0 <= self.position_hz <= self.control_hz:
            raise ValueError(f"position_hz {self.position_hz} must be within 1..control_hz")

    def hover_thrust(self) -> float:
        return self.mass_kg * self.gravity_m_s2 / (4.0 * self.max_thrust_n)

    def replace(self, **kw: Any) -> SimParams:
        return dataclasses.replace(self, **kw)

    @classmethod
    def from_mapping(cls, data: dict[str, Any], base: SimParams | None = None) -> SimParams:
        base = base or cls()
        known = {f.name for f in dataclasses.fields(cls)}
        kw: dict[str, Any] = {}
        px4 = dict(base.px4)
        for k, v in data.items():
            if k == "px4":
                if not isinstance(v, dict):
                    raise ValueError("[px4] must be a table of PX4 parameter names")
                px4.update(v)
            elif k in PX4_PARAM_SPECS:
                px4[k] = v
            elif k in known:
                kw[k] = v  # checked (and coerced) by __post_init__
            else:
                raise ValueError(f"unknown sim parameter {k!r}")
        kw["px4"] = px4
        return dataclasses.replace(base, **kw)

    @classmethod
    def from_file(cls, path: str | Path, base: SimParams | None = None) -> SimParams:
        p = Path(path)
        data = settings.read_table(p, "sim parameter file", error=ValueError)
        try:
            return cls.from_mapping(data, base)
        except ValueError as exc:
            raise ValueError(f"{p}: {exc}") from None


def describe() -> str:
    """All parameters with defaults (for --help)."""
    lines = ["sim parameters (SimParams; units in the names):"]
    for f in dataclasses.fields(SimParams):
        if f.name == "px4":
            continue
        lines.append(f"  {f.name} = {getattr(SimParams(), f.name)!r}")
    lines.append("PX4 parameters ([px4] table, also over MAVLink PARAM_*):")
    for k, (v, _t, d) in PX4_PARAM_SPECS.items():
        lines.append(f"  {k} = {v!r}  ({d})")
    return "\n".join(lines)
