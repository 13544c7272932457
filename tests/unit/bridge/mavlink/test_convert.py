"""MAVLink messages to the schemas (mavlink/convert.py): IMU timing, barometer, local position,
attitude, vehicle state, GPS and SIH's ground truth. Pure."""

from __future__ import annotations

import math

import pytest

from schemas.frames import euler_to_quat
from services.px4 import mavlink as mav
from services.px4_bridge.mavlink import convert

enc = mav.MAVLink(None, 1, 1)


ALL = 0x3F | mav.HIGHRES_PRESSURE_ALT | mav.HIGHRES_TEMPERATURE


def roundtrip(msg):
    """Encode with pymavlink and parse back, as the bridge sees it."""
    p = mav.MAVLink(None, 245, 190)
    return p.parse_buffer(msg.pack(enc))[0]


def imu(t_us, fields=ALL, alt=489.8, imu_id=0):
    return roundtrip(enc.highres_imu_encode(t_us, -0.03, 0.07, -9.82, 0.01, 0.02, -0.03, 0, 0, 0, 955.8, 0, alt,
                                            25.0, fields, imu_id))


LAT0, LON0, H0 = 47.397742, 8.545594, 488.0  # SIH_LOC_LAT0 / LON0 / H0 (PX4's defaults)


def gps_raw(fix=3, t_us=0, lat=LAT0, lon=LON0, alt_m=H0 + 1.5, vel=123, cog=9000, sats=12, h_acc=800, v_acc=1200,
            vel_acc=300):
    return roundtrip(enc.gps_raw_int_encode(t_us, fix, round(lat * 1e7), round(lon * 1e7), round(alt_m * 1e3),
                                            90, 120, vel, cog, sats, 0, h_acc, v_acc, vel_acc, 0, 0))


def hil_state(north_m=0.0, east_m=0.0, up_m=0.0, q=(1.0, 0.0, 0.0, 0.0), v_cm_s=(0, 0, 0), rates=(0.0, 0.0, 0.0)):
    lat = LAT0 + math.degrees(north_m / convert.EARTH_RADIUS_M)
    lon = LON0 + math.degrees(east_m / (convert.EARTH_RADIUS_M * math.cos(math.radians(LAT0))))
    return roundtrip(enc.hil_state_quaternion_encode(0, q, *rates, round(lat * 1e7), round(lon * 1e7),
                                                     round((H0 + up_m) * 1e3), *v_cm_s, 0, 0, 0, 0, -9))


def test_imu_sample_fields_units_and_dt_from_consecutive_time_usec():
    c = convert.ImuConverter(nominal_dt_s=0.004)
    a = c.convert(imu(1_000_000), rx_us=42)
    assert a.t_us == 1_000_000 and a.rx_us == 42 and a.accel_dt_s == 0.004
    assert a.accel_m_s2 == pytest.approx((-0.03, 0.07, -9.82)) and a.gyro_rad_s == pytest.approx((0.01, 0.02, -0.03))
    assert a.pressure_alt_m == pytest.approx(489.8) and a.temperature_c == pytest.approx(25.0)
    b = c.convert(imu(1_004_270), rx_us=43)
    assert b.accel_dt_s == pytest.approx(0.00427) and b.gyro_dt_s == b.accel_dt_s


def test_imu_without_baro_bit_has_nan_pressure_alt():
    s = convert.ImuConverter().convert(imu(5, fields=0x3F), 0)
    assert math.isnan(s.pressure_alt_m) and math.isnan(s.temperature_c)


def test_imu_duplicate_time_is_dropped_and_a_reboot_restarts_the_interval():
    c = convert.ImuConverter(nominal_dt_s=0.004)
    c.convert(imu(1_000_000), 0)
    assert c.convert(imu(1_000_000), 0) is None and c.timing.duplicates == 1
    back = c.convert(imu(10), 0)  # PX4 rebooted: its clock went back
    assert back.accel_dt_s == 0.004 and c.timing.clock_jumps == 1
    after = c.convert(imu(4_010), 0)  # the interval counts from the new clock
    assert after.accel_dt_s == pytest.approx(0.004) and c.timing.clock_jumps == 1 and c.timing.gaps == 0


@pytest.mark.parametrize("gap_us", [60_000, 200_000, 500_000, 5_000_000])
def test_imu_gap_keeps_the_true_dt_for_the_estimator_to_flag(gap_us):
    c = convert.ImuConverter(nominal_dt_s=0.004)
    c.convert(imu(1_000_000), 0)
    s = c.convert(imu(1_000_000 + gap_us), 0)  # datagrams lost, or the link was down
    assert s.accel_dt_s == pytest.approx(gap_us * 1e-6) and s.gyro_dt_s == s.accel_dt_s
    assert c.timing.gaps == 1 and c.timing.clock_jumps == 0
    assert c.convert(imu(1_004_000 + gap_us), 0).accel_dt_s == pytest.approx(0.004)


def test_imu_other_ids_are_not_published():
    c = convert.ImuConverter(imu_id=0)
    assert c.convert(imu(1, imu_id=1), 0) is None and c.other_ids == 1


def test_local_position_and_validity_from_nan():
    m = roundtrip(enc.local_position_ned_encode(1234, 1.0, 2.0, -3.0, 0.1, 0.2, -0.3))
    lp = convert.local_position(m, rx_us=7, reset_counter=2)
    assert lp.t_us == 1_234_000 and lp.rx_us == 7 and lp.z_reset_counter == 2
    assert (lp.x_ned_m, lp.y_ned_m, lp.z_ned_m) == pytest.approx((1.0, 2.0, -3.0))
    assert lp.xy_valid and lp.z_valid and lp.v_xy_valid and lp.v_z_valid
    m = roundtrip(enc.local_position_ned_encode(1, float("nan"), 0.0, 0.0, 0.0, 0.0, float("nan")))
    lp = convert.local_position(m, 0)
    assert not lp.xy_valid and lp.z_valid and not lp.v_z_valid


def test_attitude_from_quaternion_and_from_euler_agree():
    roll, pitch, yaw = 0.1, -0.2, 1.0
    q = euler_to_quat(roll, pitch, yaw)
    a = convert.attitude_from_quaternion(roundtrip(enc.attitude_quaternion_encode(500, *q, 0.1, 0.2, 0.3)), 9)
    assert a.t_us == 500_000 and a.rx_us == 9
    assert (a.roll_rad, a.pitch_rad, a.yaw_rad) == pytest.approx((roll, pitch, yaw), abs=1e-6)
    assert a.rollspeed_rad_s == pytest.approx(0.1)
    e = convert.attitude_from_euler(roundtrip(enc.attitude_encode(500, roll, pitch, yaw, 0.1, 0.2, 0.3)), 9)
    assert e.q_wxyz == pytest.approx(a.q_wxyz, abs=1e-6)


@pytest.mark.parametrize("bad", [math.inf, -math.inf, math.nan])
def test_an_attitude_with_a_non_finite_value_is_none_never_a_raise_or_a_nan_quaternion(bad):
    # ATTITUDE with yaw = inf once raised "math domain error" (tests/integration/test_fuzz.py)
    assert convert.attitude_from_euler(roundtrip(enc.attitude_encode(500, 0.1, 0.2, bad, 0.1, 0.2, 0.3)), 9) is None
    assert convert.attitude_from_euler(roundtrip(enc.attitude_encode(500, 0.1, 0.2, 0.3, bad, 0.2, 0.3)), 9) is None
    q = enc.attitude_quaternion_encode(500, 1.0, 0.0, bad, 0.0, 0.1, 0.2, 0.3)
    assert convert.attitude_from_quaternion(roundtrip(q), 9) is None


def test_vehicle_state_reports_changes_and_failsafe():
    v = convert.VehicleState()
    assert v.on_heartbeat(0x1D, 0x03040000, 3)
    assert v.nav_state_name == "AUTO_LOITER" and not v.armed
    assert not v.on_heartbeat(0x1D, 0x03040000, 3)  # nothing new
    assert v.on_heartbeat(0x9D, 0x00060000, 4) and v.armed and v.nav_state == 14
    assert v.on_heartbeat(0x9D, 0x00060000, mav.MAV_STATE_CRITICAL) and v.failsafe
    assert v.on_extended_sys_state(2) and not v.on_extended_sys_state(2)
    st = v.to_status(link_up=True)
    assert st.landed_state_name == "IN_AIR" and st.nav_state_name == "OFFBOARD" and st.failsafe


def test_prearm_ok_from_the_sys_status_prearm_check_bit():
    v = convert.VehicleState()
    pre = mav.MAV_SYS_STATUS_PREARM_CHECK
    assert v.prearm_ok is None and not v.on_sys_status(80, 0, 0)  # not reported: stays None
    assert v.on_sys_status(80, pre, pre) and v.prearm_ok is True and v.battery_remaining_pct == 80
    assert not v.on_sys_status(79, pre, pre)
    assert v.on_sys_status(79, pre | 1, 1) and v.prearm_ok is False
    assert v.to_status(link_up=True).prearm_ok is False


@pytest.mark.parametrize("fix", [0, 1, 2])
def test_gps_without_a_3d_fix_is_not_published(fix):
    assert convert.gps_sample(gps_raw(fix=fix), 5_000_000, 42) is None


def test_gps_fix_in_degrees_metres_and_radians():
    g = convert.gps_sample(gps_raw(), 5_000_000, 42)
    assert g.fix_type == 3 and g.satellites == 12
    assert g.t_us == 5_000_000 and g.rx_us == 42  # PX4 SITL sends time_usec 0: PX4's clock at reception
    assert g.lat_deg == pytest.approx(LAT0, abs=1e-7) and g.lon_deg == pytest.approx(LON0, abs=1e-7)
    assert g.alt_msl_m == pytest.approx(H0 + 1.5, abs=1e-3)
    assert g.ground_speed_m_s == pytest.approx(1.23) and g.course_rad == pytest.approx(math.pi / 2)
    assert (g.h_acc_m, g.v_acc_m, g.vel_acc_m_s) == pytest.approx((0.8, 1.2, 0.3))
    # a receiver that stamps its fix: its own time
    assert convert.gps_sample(gps_raw(fix=6, t_us=7_000_123), 5_000_000, 42).t_us == 7_000_123


def test_gps_unknown_values_are_nan():
    g = convert.gps_sample(gps_raw(vel=65535, cog=65535, h_acc=0, v_acc=0, vel_acc=0), 1, 2)
    assert g is not None
    for v in (g.ground_speed_m_s, g.course_rad, g.h_acc_m, g.v_acc_m, g.vel_acc_m_s):
        assert math.isnan(v)
    assert g.lat_deg == pytest.approx(LAT0, abs=1e-7)  # the fix itself is still there


def test_ground_truth_waits_for_the_origin_and_falls_back_to_the_first_sample():
    c = convert.TruthConverter()
    assert c.convert(hil_state(north_m=3.0, up_m=0.2), 1_000, 1) is None  # origin unknown: nothing yet
    assert c.last is not None and c.origin is None
    assert c.fallback_origin() and c.origin_source == "first ground-truth sample"
    g = c.convert(hil_state(north_m=3.0, up_m=1.2), 2_000, 2)
    assert g.position_ned_m == pytest.approx((0.0, 0.0, -1.0), abs=0.02)  # relative to that first sample
    assert not convert.TruthConverter().fallback_origin()  # no sample yet: no origin either


def test_ground_truth_ned_relative_to_sihs_origin():
    c = convert.TruthConverter()
    c.set_origin(LAT0, LON0, H0, source="SIH_LOC_LAT0/LON0/H0")
    g = c.convert(hil_state(north_m=100.0, east_m=-50.0, up_m=7.5, v_cm_s=(120, -45, -80), rates=(0.1, -0.2, 0.3)),
                  t_us=12_345_678, rx_us=99)
    assert g.t_us == 12_345_678 and g.rx_us == 99  # HIL_STATE_QUATERNION's own time_usec is 0
    assert g.position_ned_m == pytest.approx((100.0, -50.0, -7.5), abs=0.02)  # 1e-7 deg is ~1 cm
    assert g.velocity_ned_m_s == pytest.approx((1.2, -0.45, -0.8))
    assert g.angular_velocity_frd_rad_s == pytest.approx((0.1, -0.2, 0.3))
    assert all(math.isnan(v) for v in (*g.specific_force_frd_m_s2, *g.motor_thrust_n))  # SIH does not say
    assert not g.on_ground
    rest = c.convert(hil_state(), 1, 1)
    assert rest.position_ned_m == pytest.approx((0.0, 0.0, 0.0), abs=0.02) and rest.on_ground


def test_ground_truth_quaternion_sign_is_normalised_to_w_positive():
    c = convert.TruthConverter()
    c.set_origin(LAT0, LON0, H0, source="test")
    yaw = 2.0
    q = euler_to_quat(0.1, -0.05, yaw)
    pos = c.convert(hil_state(q=q), 1, 1)
    neg = c.convert(hil_state(q=tuple(-v for v in q)), 2, 2)  # the same rotation, w < 0
    assert neg.q_wxyz[0] >= 0.0
    assert neg.q_wxyz == pytest.approx(pos.q_wxyz, abs=1e-6)
    assert (neg.roll_rad, neg.pitch_rad, neg.yaw_rad) == pytest.approx((0.1, -0.05, yaw), abs=1e-5)
