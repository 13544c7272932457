"""Schemas <-> filter (pure): feed ImuSample / LocalPosition / BaroAltitude into an EKF and build
the EstimatorState it publishes."""

from __future__ import annotations

from schemas.messages import BaroAltitude, EstimatorHealth, EstimatorState, ImuSample, LocalPosition
from services.estimator.ekf import EkfBase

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


def estimator_state(ekf: EkfBase, t_us: int, with_covariance: bool = True, alt_source: str = "") -> EstimatorState:
    """The estimate now; ``t_us`` is the IMU sample it used."""
    x = ekf.state()
    h = {k: v for k, v in ekf.health().items() if k in _HEALTH_FIELDS}
    h["alt_source"] = alt_source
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
        covariance=ekf.covariance() if with_covariance else [],
        innovations=ekf.innovations(),
        health=EstimatorHealth(**h),
        nis=ekf.nis(),
    )
