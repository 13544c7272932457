"""Schemas <-> filter (pure): feed ImuSample / LocalPosition / BaroAltitude / GpsSample / ... into an
EKF (and its horizontal channel, ``ekf.horizontal``) and build the EstimatorState it publishes:
:func:`estimator_state` is the one builder (the service, the socket-free flights of
``harness/simflight.py``, the benchmarks)."""

from __future__ import annotations

import dataclasses
import math

from schemas.messages import (
    AttitudeSetpoint,
    BaroAltitude,
    EstimatorCovariance,
    EstimatorHealth,
    EstimatorState,
    GpsSample,
    HorizontalHealth,
    ImuSample,
    LocalPosition,
    Px4Attitude,
    VehicleIdentity,
    VehicleStatus,
)
from services.estimator.ekf import EkfBase
from services.px4.clock import Px4Clock
from services.px4.mavlink import MAV_LANDED_STATE_ON_GROUND, MAV_LANDED_STATE_UNDEFINED

# EstimatorHealth fields the filter's health() fills
_HEALTH_FIELDS = frozenset(EstimatorHealth.__struct_fields__)


def feed_imu(ekf: EkfBase, m: ImuSample) -> int:
    a = m.accel_m_s2
    g = m.gyro_rad_s
    return ekf.imu(m.t_us, a[0], a[1], a[2], g[0], g[1], g[2], m.accel_dt_s, m.gyro_dt_s,
                   m.accel_clipping, m.gyro_clipping)


def feed_local_position(ekf: EkfBase, m: LocalPosition) -> int | None:
    """None when PX4 says its z is not valid (not an altimeter sample)."""
    if not m.z_valid:
        return None
    return ekf.altimeter(m.t_us, m.z_ned_m, m.z_reset_counter)


def feed_baro(ekf: EkfBase, m: BaroAltitude) -> int:
    return ekf.altimeter(m.t_us, m.z_ned_m, m.reset_counter)


def feed_clock(clock: Px4Clock, m: ImuSample) -> None:
    """The newest IMU sample (its PX4 ``t_us`` and the host time ``rx_us`` the bridge received it)
    maps host wall time to PX4's clock; a sample without a receive time does not map."""
    if m.rx_us > 0:
        clock.observe(m.t_us, m.rx_us)


def setpoint_thrust(m: AttitudeSetpoint) -> float:
    if m.thrust is not None:
        return m.thrust
    if m.thrust_body is not None:
        return -m.thrust_body[2]
    return math.nan


def feed_setpoint(ekf: EkfBase, m: AttitudeSetpoint, clock: Px4Clock) -> None:
    """The commanded thrust for the thrust model, on PX4's clock: the IMU sample it answers, or
    (idle stream) its host time mapped through the newest IMU sample."""
    t = m.sample_t_us if m.sample_t_us > 0 else clock.now_us(m.t_us)
    thrust = setpoint_thrust(m)
    if t > 0 and thrust == thrust:
        ekf.thrust(t, thrust)


def gps_velocity_ne(m: GpsSample) -> tuple[float, float]:
    """North/east velocity (m/s) from ground speed and course; NaN when either is unknown or not
    finite (an infinite course once raised here: tests/flight/test_fuzz.py), 0 at rest (where the
    course is meaningless)."""
    v, c = m.ground_speed_m_s, m.course_rad
    known = math.isfinite(v) and math.isfinite(c)
    vn = v * math.cos(c) if known else math.nan
    ve = v * math.sin(c) if known else math.nan
    if math.isfinite(v) and v < 0.005:  # at rest the course is meaningless
        vn = ve = 0.0
    return vn, ve


def feed_gps(ekf: EkfBase, m: GpsSample) -> int:
    """The EKF's GPS altitude and velocity, and the horizontal channel's position and velocity (its
    verdict counted by reason in its health)."""
    vn, ve = gps_velocity_ne(m)
    hz = ekf.horizontal
    if hz is not None:
        hz.gps(m.t_us, m.fix_type, m.lat_deg, m.lon_deg, vn, ve, m.h_acc_m, m.vel_acc_m_s)
    return ekf.gps(m.t_us, m.alt_msl_m, vn, ve)


def feed_attitude(ekf: EkfBase, m: Px4Attitude) -> None:
    ekf.heading(m.yaw_rad)


def feed_status(ekf: EkfBase, m: VehicleStatus) -> None:
    if not m.link_up:
        return
    ls = m.landed_state
    on_ground = None if ls == MAV_LANDED_STATE_UNDEFINED else ls == MAV_LANDED_STATE_ON_GROUND
    ekf.vehicle_state(m.armed, on_ground)


def feed_message(ekf: EkfBase, m: object) -> bool:
    """Any input the default model takes without a clock (IMU, barometer, GPS, PX4's attitude and
    status) to its feeder; False for another message."""
    if isinstance(m, ImuSample):
        feed_imu(ekf, m)
    elif isinstance(m, BaroAltitude):
        feed_baro(ekf, m)
    elif isinstance(m, GpsSample):
        feed_gps(ekf, m)
    elif isinstance(m, Px4Attitude):
        feed_attitude(ekf, m)
    elif isinstance(m, VehicleStatus):
        feed_status(ekf, m)
    else:
        return False
    return True


def estimator_state(ekf: EkfBase, t_us: int, alt_source: str = "", imu_rx_us: int = 0,
                    imu_pub_us: int = 0) -> EstimatorState:
    """The estimate now, without the covariance (estimator_covariance); ``t_us`` is the IMU sample
    it used, ``imu_rx_us`` / ``imu_pub_us`` that sample's trace (its ``rx_us`` / ``pub_us``).
    The horizontal channel's fields are NaN (``horizontal.valid`` false) without one (seed model,
    ``horizontal = false``) or before its first GPS fix; ``yaw_rad`` is the EKF's heading.
    ``vehicle``: the vertical channel's identification (:meth:`VerticalFilter.identity`) and the
    horizontal drag in use (default model; NaN otherwise)."""
    x = ekf.state()
    h = {k: v for k, v in ekf.health().items() if k in _HEALTH_FIELDS}
    h["alt_source"] = alt_source
    heading = getattr(ekf, "heading_rad", None)
    hz = ekf.horizontal
    if hz is not None:
        px, py, vx, vy, ex, ey, wx, wy = hz.output()
        hh = HorizontalHealth(**hz.health())
    else:
        px = py = vx = vy = wx = wy = math.nan
        ex = ey = 0.0
        hh = HorizontalHealth()
    vert = getattr(ekf, "vert", None)
    if vert is not None:
        vehicle = VehicleIdentity(**dataclasses.asdict(vert.identity()),
                                  drag_xy_1_s=hz.drag_xy_1_s if hz is not None else math.nan)
    else:
        vehicle = VehicleIdentity()
    return EstimatorState(
        t_us=t_us,
        model=ekf.model,
        roll_rad=x[0],
        pitch_rad=x[1],
        yaw_rate_rad_s=x[2],
        z_ned_m=x[3],
        vz_ned_m_s=x[4],
        accel_bias_z_m_s2=x[5] if len(x) > 5 else 0.0,
        state_names=list(ekf.state_names),
        state=x,
        innovations=ekf.innovations(),
        health=EstimatorHealth(**h),
        nis=ekf.nis(),
        imu_rx_us=imu_rx_us,
        imu_pub_us=imu_pub_us,
        yaw_rad=math.nan if heading is None else heading,
        x_ned_m=px,
        y_ned_m=py,
        vx_ned_m_s=vx,
        vy_ned_m_s=vy,
        ext_accel_x_ned_m_s2=ex,
        ext_accel_y_ned_m_s2=ey,
        wind_x_ned_m_s=wx,
        wind_y_ned_m_s=wy,
        horizontal=hh,
        vehicle=vehicle,
    )


def estimator_covariance(ekf: EkfBase, t_us: int) -> EstimatorCovariance:
    return EstimatorCovariance(t_us=t_us, model=ekf.model, state_names=list(ekf.state_names),
                               covariance=ekf.covariance())
