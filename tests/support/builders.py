"""Messages with sensible defaults for the unit tests: give only the fields a test is about."""

from __future__ import annotations

from schemas.messages import AttitudeSetpoint, GroundTruth, ImuSample, PositionSetpoint
from services.px4_bridge import commands

NOW_US = 1_800_000_000_000_000  # a host wall-clock time, µs


def attitude_setpoint(**kw) -> AttitudeSetpoint:
    """Level, half thrust, 5 ms before NOW_US."""
    base = {"t_us": NOW_US - 5_000, "q_wxyz": (1.0, 0.0, 0.0, 0.0), "thrust": 0.5}
    base.update(kw)
    return AttitudeSetpoint(**base)


def position_setpoint(**kw) -> PositionSetpoint:
    """5 m above the origin, yaw 0, 5 ms before NOW_US."""
    base = {"t_us": NOW_US - 5_000, "x_ned_m": 0.0, "y_ned_m": 0.0, "z_ned_m": -5.0, "yaw_rad": 0.0}
    base.update(kw)
    return PositionSetpoint(**base)


def imu_sample(i: int) -> ImuSample:
    """The i-th sample of a level IMU at rest (t_us = i)."""
    return ImuSample(t_us=i, accel_m_s2=(0.0, 0.0, -9.81), gyro_rad_s=(0.0, 0.0, 0.001 * i),
                     accel_dt_s=0.001, gyro_dt_s=0.001)


def ground_truth(i: int) -> GroundTruth:
    """The i-th truth sample of a hover i metres up (t_us = i)."""
    return GroundTruth(t_us=i, position_ned_m=(0.0, 0.0, -1.0 * i), velocity_ned_m_s=(0.0, 0.0, 0.0),
                       q_wxyz=(1.0, 0.0, 0.0, 0.0), roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0,
                       angular_velocity_frd_rad_s=(0.0, 0.0, 0.0), specific_force_frd_m_s2=(0.0, 0.0, -9.81),
                       motor_thrust_n=(2.45, 2.45, 2.45, 2.45), on_ground=False)


def command_outcome(ok: bool = True, value: float | None = None, message: str = "ok") -> commands.Outcome:
    """A command transaction's verdict: ACCEPTED, or FAILED."""
    return commands.Outcome(ok=ok, result=0 if ok else 4, result_name="ACCEPTED" if ok else "FAILED",
                            message=message, param_value=value)
