"""MAVLink messages (parsed by pymavlink) to the project's schemas. Pure: no I/O, no clock; the
host receive time comes in as ``rx_us``.

Frames: PX4 already sends HIGHRES_IMU in body FRD (m/s², rad/s), LOCAL_POSITION_NED in NED and
quaternions (w, x, y, z) rotating body FRD into NED, so no axis changes are needed here.
"""

from __future__ import annotations

import math

from schemas.enums import LandedState
from schemas.frames import attitude, euler_to_quat
from schemas.messages import GpsSample, GroundTruth, ImuSample, LocalPosition, Px4Attitude, VehicleStatus
from services.px4 import mavlink as mav
from services.px4 import modes
from services.px4_bridge.samples import IMU_GAP_S, NOMINAL_IMU_DT_S, ImuTiming

_nan = float("nan")


# --- IMU and barometer ----------------------------------------------------------------------


class ImuConverter:
    """HIGHRES_IMU -> ImuSample, timed by the rule both links share (samples.ImuTiming). Only the
    configured IMU id is published (``other_ids`` counts the rest). HIGHRES_IMU carries no
    clipping information, so the clipping flags stay 0."""

    def __init__(self, nominal_dt_s: float = NOMINAL_IMU_DT_S, gap_s: float = IMU_GAP_S, imu_id: int = 0) -> None:
        self.timing = ImuTiming(nominal_dt_s, gap_s)
        self.imu_id = imu_id
        self.other_ids = 0

    def convert(self, m, rx_us: int) -> ImuSample | None:
        if getattr(m, "id", 0) != self.imu_id:
            self.other_ids += 1
            return None
        dt = self.timing.dt_s(m.time_usec)
        if dt is None:
            return None
        fu = m.fields_updated
        return ImuSample(
            t_us=m.time_usec,
            rx_us=rx_us,
            accel_m_s2=(m.xacc, m.yacc, m.zacc),
            gyro_rad_s=(m.xgyro, m.ygyro, m.zgyro),
            accel_dt_s=dt,
            gyro_dt_s=dt,
            pressure_alt_m=m.pressure_alt if fu & mav.HIGHRES_PRESSURE_ALT else _nan,
            temperature_c=m.temperature if fu & mav.HIGHRES_TEMPERATURE else _nan,
        )


# --- GPS and ground truth -------------------------------------------------------------------

EARTH_RADIUS_M = 6371000.0  # PX4's CONSTANTS_RADIUS_OF_EARTH (lib/geo), its flat-earth projection


def gps_sample(m, t_us: int, rx_us: int) -> GpsSample | None:
    """GPS_RAW_INT -> GpsSample (None without a 3D fix: nothing to fuse). UINT16_MAX / 0 mark
    unknown values in the message; they become NaN."""
    if m.fix_type < 3:
        return None
    course = math.radians(m.cog / 100.0) if m.cog != 65535 else _nan
    speed = m.vel / 100.0 if m.vel != 65535 else _nan

    def acc(v: int, scale: float) -> float:
        return v * scale if v > 0 else _nan

    return GpsSample(
        t_us=m.time_usec or t_us, rx_us=rx_us, fix_type=m.fix_type, lat_deg=m.lat * 1e-7, lon_deg=m.lon * 1e-7,
        alt_msl_m=m.alt * 1e-3, ground_speed_m_s=speed, course_rad=course,
        h_acc_m=acc(getattr(m, "h_acc", 0), 1e-3), v_acc_m=acc(getattr(m, "v_acc", 0), 1e-3),
        vel_acc_m_s=acc(getattr(m, "vel_acc", 0), 1e-3), satellites=m.satellites_visible,
    )


class TruthConverter:
    """PX4 SIH's ground truth, HIL_STATE_QUATERNION (src/modules/mavlink/streams/HIL_STATE_QUATERNION.hpp:
    the true attitude, body rates, lat/lon, ``alt`` mm AMSL, NED velocity cm/s; it leaves
    ``time_usec`` 0 and its ``xacc`` is the NED acceleration cut to whole m/s^2, so neither is used)
    -> GroundTruth, NED relative to SIH's ground origin (parameters SIH_LOC_LAT0, SIH_LOC_LON0,
    SIH_LOC_H0: the flat ground SIH lands on is at H0, so z = 0 on the ground).

    Until the origin is known (:meth:`set_origin`), nothing is converted; ``fallback_origin``
    takes the first sample's position instead (the vehicle on the ground at boot), for a SIH whose
    parameters cannot be read."""

    def __init__(self) -> None:
        self.origin: tuple[float, float, float] | None = None  # lat deg, lon deg, alt m AMSL
        self.origin_source = ""
        self._cos_lat0 = 1.0
        self.last: tuple[float, float, float] | None = None

    def set_origin(self, lat_deg: float, lon_deg: float, alt_m: float, source: str) -> None:
        self.origin = (lat_deg, lon_deg, alt_m)
        self.origin_source = source
        self._cos_lat0 = math.cos(math.radians(lat_deg))

    def fallback_origin(self) -> bool:
        if self.origin is None and self.last is not None:
            self.set_origin(*self.last, source="first ground-truth sample")
        return self.origin is not None

    def convert(self, m, t_us: int, rx_us: int) -> GroundTruth | None:
        lat, lon, alt = m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3
        self.last = (lat, lon, alt)
        if self.origin is None:
            return None
        lat0, lon0, alt0 = self.origin
        north = math.radians(lat - lat0) * EARTH_RADIUS_M
        east = math.radians(lon - lon0) * EARTH_RADIUS_M * self._cos_lat0
        z = -(alt - alt0)
        q, roll, pitch, yaw = attitude(*m.attitude_quaternion)
        vel = (m.vx / 100.0, m.vy / 100.0, m.vz / 100.0)
        return GroundTruth(
            t_us=t_us, rx_us=rx_us, position_ned_m=(north, east, z), velocity_ned_m_s=vel,
            q_wxyz=q, roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw,
            angular_velocity_frd_rad_s=(m.rollspeed, m.pitchspeed, m.yawspeed),
            specific_force_frd_m_s2=(_nan, _nan, _nan), motor_thrust_n=(_nan, _nan, _nan, _nan),
            # SIH's ground stops the vehicle dead (its velocity becomes exactly 0); the ground is flat
            # only to ~0.2 m around H0 (SIH computes the contact from a geodetic altitude), so the
            # height alone cannot tell
            on_ground=m.vx == 0 and m.vy == 0 and m.vz == 0 and z > -0.5,
        )


# --- position and attitude ------------------------------------------------------------------


def local_position(m, rx_us: int, reset_counter: int = 0) -> LocalPosition:
    """LOCAL_POSITION_NED (time_boot_ms) -> LocalPosition. The message has no validity flags;
    a NaN component marks that part invalid."""
    xy = math.isfinite(m.x) and math.isfinite(m.y)
    vxy = math.isfinite(m.vx) and math.isfinite(m.vy)
    return LocalPosition(
        t_us=m.time_boot_ms * 1000, rx_us=rx_us,
        x_ned_m=m.x, y_ned_m=m.y, z_ned_m=m.z, vx_ned_m_s=m.vx, vy_ned_m_s=m.vy, vz_ned_m_s=m.vz,
        xy_valid=xy, z_valid=math.isfinite(m.z), v_xy_valid=vxy, v_z_valid=math.isfinite(m.vz),
        z_reset_counter=reset_counter,
    )


def attitude_from_quaternion(m, rx_us: int) -> Px4Attitude | None:
    """ATTITUDE_QUATERNION -> Px4Attitude (Euler angles derived from the quaternion); None when a
    value is not finite (nothing to derive an attitude from: dropped, counted by the caller)."""
    if not all(map(math.isfinite, (m.q1, m.q2, m.q3, m.q4, m.rollspeed, m.pitchspeed, m.yawspeed))):
        return None
    q, roll, pitch, yaw = attitude(m.q1, m.q2, m.q3, m.q4)
    return Px4Attitude(
        t_us=m.time_boot_ms * 1000, rx_us=rx_us, q_wxyz=q, roll_rad=roll, pitch_rad=pitch,
        yaw_rad=yaw, rollspeed_rad_s=m.rollspeed, pitchspeed_rad_s=m.pitchspeed, yawspeed_rad_s=m.yawspeed,
    )


def attitude_from_euler(m, rx_us: int) -> Px4Attitude | None:
    """ATTITUDE -> Px4Attitude (quaternion derived from the Euler angles); None when a value is
    not finite (the quaternion's sine of an infinite angle raises: found by tests/integration/test_fuzz.py)."""
    if not all(map(math.isfinite, (m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed))):
        return None
    return Px4Attitude(
        t_us=m.time_boot_ms * 1000, rx_us=rx_us, q_wxyz=euler_to_quat(m.roll, m.pitch, m.yaw),
        roll_rad=m.roll, pitch_rad=m.pitch, yaw_rad=m.yaw, rollspeed_rad_s=m.rollspeed,
        pitchspeed_rad_s=m.pitchspeed, yawspeed_rad_s=m.yawspeed,
    )


# --- vehicle state --------------------------------------------------------------------------


class VehicleState:
    """What PX4 says about itself (HEARTBEAT, EXTENDED_SYS_STATE, SYS_STATUS). Each ``on_*``
    returns True when something a subscriber cares about changed (armed, mode, landed state,
    failsafe), so the bridge can publish on change."""

    def __init__(self) -> None:
        self.heartbeat_seen = False
        self.armed = False
        self.base_mode = 0
        self.custom_mode = 0
        self.main_mode = 0
        self.sub_mode = 0
        self.nav_state = -1
        self.nav_state_name = "UNKNOWN"
        self.system_status = 0
        self.landed_state = LandedState.UNDEFINED
        self.battery_remaining_pct = -1
        self.prearm_ok: bool | None = None
        self.vehicle_type = 0
        self.autopilot = 0

    def on_heartbeat(self, base_mode: int, custom_mode: int, system_status: int, vehicle_type: int = 0,
                     autopilot: int = 0) -> bool:
        before = self._key()
        self.heartbeat_seen = True
        self.base_mode = base_mode
        self.custom_mode = custom_mode
        self.system_status = system_status
        self.vehicle_type = vehicle_type
        self.autopilot = autopilot
        self.armed = modes.is_armed(base_mode)
        self.nav_state, self.nav_state_name, self.main_mode, self.sub_mode = modes.nav_state_from_heartbeat(
            base_mode, custom_mode)
        return self._key() != before

    def on_extended_sys_state(self, landed_state: int) -> bool:
        landed_state = LandedState.of(landed_state)  # one MAVLink does not define: UNDEFINED
        changed = landed_state != self.landed_state
        self.landed_state = landed_state
        return changed

    def on_sys_status(self, battery_remaining: int, sensors_present: int = 0, sensors_health: int = 0) -> bool:
        """Battery, and PX4's pre-arm verdict: the MAV_SYS_STATUS_PREARM_CHECK health bit (None when
        the autopilot does not report the bit as present)."""
        self.battery_remaining_pct = int(battery_remaining)
        before = self.prearm_ok
        if sensors_present & mav.MAV_SYS_STATUS_PREARM_CHECK:
            self.prearm_ok = bool(sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK)
        else:
            self.prearm_ok = None
        return self.prearm_ok != before

    @property
    def failsafe(self) -> bool:
        """PX4's HEARTBEAT reports an armed failsafe as MAV_STATE_CRITICAL (and worse)."""
        return self.system_status in (mav.MAV_STATE_CRITICAL, mav.MAV_STATE_EMERGENCY,
                                      mav.MAV_STATE_FLIGHT_TERMINATION)

    def _key(self) -> tuple:
        return (self.armed, self.nav_state, self.main_mode, self.sub_mode, self.landed_state, self.failsafe,
                self.prearm_ok)

    def to_status(self, **kw) -> VehicleStatus:
        return VehicleStatus(
            armed=self.armed, nav_state=self.nav_state, nav_state_name=self.nav_state_name,
            main_mode=self.main_mode, sub_mode=self.sub_mode, base_mode=self.base_mode,
            custom_mode=self.custom_mode, system_status=self.system_status, landed_state=self.landed_state,
            landed_state_name=mav.LANDED_STATE_NAMES.get(self.landed_state, f"UNKNOWN({self.landed_state})"),
            failsafe=self.failsafe, prearm_ok=self.prearm_ok, battery_remaining_pct=self.battery_remaining_pct,
            **kw,
        )
