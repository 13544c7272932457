"""MAVLink -> schema conversion, link bookkeeping, TIMESYNC, encodings and connection strings."""

from __future__ import annotations

import math
import struct

import pytest

from schemas.frames import euler_to_quat
from services.px4 import mavlink as mav
from services.px4_bridge.mavlink import convert
from services.px4_bridge.mavlink.link import LinkMonitor, RateMeter, SeqTracker, TimesyncEstimator
from services.px4_bridge.mavlink.transport import parse_connection

enc = mav.MAVLink(None, 1, 1)
ALL = 0x3F | mav.HIGHRES_PRESSURE_ALT | mav.HIGHRES_TEMPERATURE


def roundtrip(msg):
    """Encode with pymavlink and parse back, as the bridge sees it."""
    p = mav.MAVLink(None, 245, 190)
    return p.parse_buffer(msg.pack(enc))[0]


def imu(t_us, fields=ALL, alt=489.8, imu_id=0):
    return roundtrip(enc.highres_imu_encode(t_us, -0.03, 0.07, -9.82, 0.01, 0.02, -0.03, 0, 0, 0, 955.8, 0, alt,
                                            25.0, fields, imu_id))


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
    assert c.convert(imu(1_000_000), 0) is None and c.duplicates == 1
    back = c.convert(imu(10), 0)  # PX4 rebooted: its clock went back
    assert back.accel_dt_s == 0.004 and c.clock_jumps == 1
    after = c.convert(imu(4_010), 0)  # the interval counts from the new clock
    assert after.accel_dt_s == pytest.approx(0.004) and c.clock_jumps == 1 and c.gaps == 0


@pytest.mark.parametrize("gap_us", [60_000, 200_000, 500_000, 5_000_000])
def test_imu_gap_keeps_the_true_dt_for_the_estimator_to_flag(gap_us):
    c = convert.ImuConverter(nominal_dt_s=0.004)
    c.convert(imu(1_000_000), 0)
    s = c.convert(imu(1_000_000 + gap_us), 0)  # datagrams lost, or the link was down
    assert s.accel_dt_s == pytest.approx(gap_us * 1e-6) and s.gyro_dt_s == s.accel_dt_s
    assert c.gaps == 1 and c.clock_jumps == 0
    assert c.convert(imu(1_004_000 + gap_us), 0).accel_dt_s == pytest.approx(0.004)


def test_imu_other_ids_are_not_published():
    c = convert.ImuConverter(imu_id=0)
    assert c.convert(imu(1, imu_id=1), 0) is None and c.other_ids == 1


def test_baro_z_is_down_positive_relative_to_the_first_sample():
    b = convert.BaroConverter()
    first = b.convert(10, 489.8, 1)
    assert first.z_ned_m == 0.0 and first.pressure_alt_amsl_m == 489.8
    up = b.convert(20, 494.8, 2)
    assert up.z_ned_m == pytest.approx(-5.0)
    assert b.convert(30, float("nan"), 3) is None and b.rejected == 1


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


def test_link_monitor_lost_after_timeout_and_reconnect_counted():
    lm = LinkMonitor(timeout_s=3.0)
    assert lm.check(10.0) is None and not lm.up
    assert lm.on_heartbeat(0.0) == "up"
    assert lm.on_heartbeat(1.0) is None
    assert lm.check(3.9) is None
    assert lm.check(4.01) == "lost" and not lm.up
    assert lm.check(5.0) is None  # reported once
    assert lm.on_heartbeat(6.0) == "reconnected" and lm.reconnects == 1 and lm.losses == 1


def test_link_monitor_stays_up_through_lost_heartbeats_while_the_autopilot_streams():
    lm = LinkMonitor(timeout_s=3.0)
    lm.on_message(0.0)
    assert not lm.up  # only a heartbeat brings the link up
    assert lm.on_heartbeat(0.0) == "up"
    for k in range(1, 50):  # heartbeats lost for 5 s, the IMU stream on
        lm.on_message(k * 0.1)
        assert lm.check(k * 0.1) is None
    assert lm.heartbeat_age(4.9) == pytest.approx(4.9)
    assert lm.check(8.0) == "lost"  # then silence


def test_seq_tracker_counts_missing_messages_per_sender_with_wrap():
    s = SeqTracker()
    for q in (250, 251, 252):
        s.update((1, 1), q)
    assert s.gaps == 0
    s.update((1, 1), 255)  # 253, 254 missing
    s.update((1, 1), 1)  # 0 missing (wrap)
    assert s.gaps == 3
    s.update((1, 100), 7)  # another component starts its own sequence
    assert s.gaps == 3
    s.update((1, 1), 1)  # duplicate: not loss
    assert s.gaps == 3


def test_rate_meter():
    r = RateMeter()
    r.sample(0.0)
    for _ in range(250):
        r.count("HIGHRES_IMU")
    r.count("HEARTBEAT")
    rates = r.sample(1.0)
    assert rates == {"HIGHRES_IMU": 250.0, "HEARTBEAT": 1.0}
    assert r.sample(2.0) == {"HIGHRES_IMU": 0.0, "HEARTBEAT": 0.0}


def test_timesync_offset_from_the_lowest_rtt_and_answers_px4s_requests():
    ts = TimesyncEstimator()
    host0 = 1_700_000_000_000_000_000
    offset = host0 - 5_000_000_000  # PX4 booted 5 s before host0
    for i, rtt in enumerate((4_000_000, 400_000, 2_000_000)):
        sent = host0 + i * 1_000_000_000
        tc1, ts1 = ts.request(sent)
        assert tc1 == 0 and ts1 == sent
        px4 = sent + rtt // 2 - offset + (100_000 if rtt > 500_000 else 0)  # asymmetry on slow answers
        assert ts.on_timesync(px4, ts1, sent + rtt) is None
    assert ts.rtt_ns == 400_000 and ts.offset_ns == offset
    assert ts.px4_us(host0 // 1000) == 5_000_000
    # an answer to a request we never sent is ignored
    assert ts.on_timesync(123, 456, host0) is None and ts.answered == 3
    # PX4's own request gets (our time, its ts1) back
    assert ts.on_timesync(0, 999, host0) == (host0, 999)


def _answer(ts: TimesyncEstimator, host_ns: int, rtt_ns: int, offset_ns: int) -> None:
    _, ts1 = ts.request(host_ns)
    ts.on_timesync(host_ns + rtt_ns // 2 - offset_ns, ts1, host_ns + rtt_ns)


def test_timesync_window_and_pending_limits_are_the_ones_given():
    ts = TimesyncEstimator(window=2, max_pending=3)
    host0, off = 1_700_000_000_000_000_000, 1_000_000_000
    _answer(ts, host0, 100_000, off)  # best RTT, then pushed out of the 2-answer window
    _answer(ts, host0 + 10**9, 900_000, off + 1_000)
    assert ts.rtt_ns == 100_000
    _answer(ts, host0 + 2 * 10**9, 800_000, off + 2_000)
    assert ts.rtt_ns == 800_000 and ts.offset_ns == off + 2_000
    first = ts.request(host0 + 3 * 10**9)[1]
    for i in range(3):
        ts.request(host0 + (4 + i) * 10**9)
    ts.on_timesync(5, first, first + 1000)  # its request is no longer among the last 3 pending
    assert ts.answered == 3


def test_timesync_restarts_after_the_host_clock_steps():
    ts = TimesyncEstimator()
    host0, off = 1_700_000_000_000_000_000, 1_000_000_000
    _answer(ts, host0, 100_000, off)  # a very good answer that would otherwise win for 10 answers
    step = -3_000_000_000  # the host clock steps back 3 s
    _answer(ts, host0 + 10**9 + step, 2_000_000, off + step)
    assert ts.offset_ns == off + step and ts.steps == 1
    _answer(ts, host0 + 2 * 10**9 + step, 1_000_000, off + step + 100_000)
    assert ts.offset_ns == off + step + 100_000 and ts.steps == 1  # ordinary jitter: no restart


def test_set_attitude_target_carries_the_thrust_body_extension():
    buf = mav.pack_set_attitude_target(enc, 77, 1, 1, 32 | 7, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.6,
                                       (0.0, 0.1, -0.6))
    m = mav.MAVLink(None, 2, 2).parse_buffer(buf)[0]
    assert m.get_type() == "SET_ATTITUDE_TARGET"  # CRC fine for a plain common-dialect reader
    assert m.thrust == pytest.approx(0.6) and m.type_mask == 39
    f = mav.unpack_set_attitude_target(m)
    assert f["thrust_body"] == pytest.approx((0.0, 0.1, -0.6)) and f["target_system"] == 1
    assert f["time_boot_ms"] == 77 and f["q"] == (1.0, 0.0, 0.0, 0.0)


def test_param_set_packs_raw_bytes_and_param_value_raw_reads_them():
    raw = struct.pack("<i", -8388607)  # a bit pattern that is a signalling NaN as float32
    buf = mav.pack_param_set(enc, 1, 1, "TEST_NEG_INT", raw, mav.MAV_PARAM_TYPE_INT32)
    m = mav.MAVLink(None, 2, 2).parse_buffer(buf)[0]
    assert m.get_type() == "PARAM_SET" and mav.payload_of(m)[:4] == raw
    assert mav.decode_param_value(raw, mav.MAV_PARAM_TYPE_INT32) == -8388607.0
    pv = mav.mavlink.MAVLink_param_value_message(b"X", 0.0, 6, 1, 0)
    payload = struct.pack("<4sHH16sB", raw, 1, 0, b"X", 6)
    m = mav.MAVLink(None, 2, 2).parse_buffer(pv._pack(enc, pv.crc_extra, payload))[0]
    assert mav.param_value_raw(m) == raw


@pytest.mark.parametrize(("text", "kind", "where"), [
    ("udpin:127.0.0.1:14540", "udpin", ("127.0.0.1", 14540)),
    ("udp:0.0.0.0:14550", "udpin", ("0.0.0.0", 14550)),
    ("udpout:10.0.0.2:14580", "udpout", ("10.0.0.2", 14580)),
    ("tcp:localhost:5760", "tcp", ("localhost", 5760)),
])
def test_network_connection_strings(text, kind, where):
    ep = parse_connection(text)
    assert ep.kind == kind and (ep.host, ep.port) == where and str(ep) == f"{kind}:{where[0]}:{where[1]}"


def test_serial_connection_strings():
    ep = parse_connection("/dev/ttyACM0:921600")
    assert ep.kind == "serial" and ep.device == "/dev/ttyACM0" and ep.baud == 921600
    assert parse_connection("serial:/dev/ttyUSB0", baud=57600).baud == 57600
    assert parse_connection("/dev/ttyS1").baud == 921600


@pytest.mark.parametrize("bad", ["", "udpin:14540", "udpin:host:port", "bogus:1.2.3.4:5", "udpout:h:0",
                                 "serial:", "serial:/dev/x:fast", "tcp:h:70000"])
def test_bad_connection_strings_raise_value_error(bad):
    with pytest.raises(ValueError):
        parse_connection(bad)


# --- GPS and PX4 SIH's ground truth ------------------------------------------------------------

LAT0, LON0, H0 = 47.397742, 8.545594, 488.0  # SIH_LOC_LAT0 / LON0 / H0 (PX4's defaults)


def gps_raw(fix=3, t_us=0, lat=LAT0, lon=LON0, alt_m=H0 + 1.5, vel=123, cog=9000, sats=12, h_acc=800, v_acc=1200,
            vel_acc=300):
    return roundtrip(enc.gps_raw_int_encode(t_us, fix, round(lat * 1e7), round(lon * 1e7), round(alt_m * 1e3),
                                            90, 120, vel, cog, sats, 0, h_acc, v_acc, vel_acc, 0, 0))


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


def hil_state(north_m=0.0, east_m=0.0, up_m=0.0, q=(1.0, 0.0, 0.0, 0.0), v_cm_s=(0, 0, 0), rates=(0.0, 0.0, 0.0)):
    lat = LAT0 + math.degrees(north_m / convert.EARTH_RADIUS_M)
    lon = LON0 + math.degrees(east_m / (convert.EARTH_RADIUS_M * math.cos(math.radians(LAT0))))
    return roundtrip(enc.hil_state_quaternion_encode(0, q, *rates, round(lat * 1e7), round(lon * 1e7),
                                                     round((H0 + up_m) * 1e3), *v_cm_s, 0, 0, 0, 0, -9))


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


# --- which of two streams of one quantity is published (sources.py) ---------------------------


def test_the_fallback_stream_only_after_the_preferred_one_fell_silent():
    from services.px4_bridge.mavlink.sources import PreferredSource

    s = PreferredSource(fallback_after_s=1.0)
    assert s.take_fallback(0.0)  # nothing preferred heard yet: the fallback flows
    assert s.take_preferred(0.5)
    assert not s.take_fallback(1.2)
    assert s.take_fallback(1.6)  # silent for more than 1 s
    assert s.take_preferred(1.7) and not s.take_fallback(1.8)


@pytest.mark.parametrize(("mode", "preferred", "fallback"), [("preferred", True, False), ("fallback", False, True)])
def test_a_forced_source_is_the_only_one(mode, preferred, fallback):
    from services.px4_bridge.mavlink.sources import PreferredSource

    s = PreferredSource(fallback_after_s=1.0, mode=mode)
    assert s.take_preferred(0.0) is preferred and s.preferred_wanted is preferred
    assert s.take_fallback(10.0) is fallback


def test_an_unknown_source_mode_is_refused():
    from services.px4_bridge.mavlink.sources import PreferredSource

    with pytest.raises(ValueError, match="source mode 'both'"):
        PreferredSource(1.0, mode="both")


# --- the autopilot the bridge talks to (link.AutopilotPin) -------------------------------------


def test_the_autopilot_is_learnt_from_its_first_heartbeat_and_others_are_dropped():
    from services.px4 import mavlink as mav
    from services.px4_bridge.mavlink.link import Admit, AutopilotPin

    pin = AutopilotPin(None, component=1)
    px4 = (mav.MAV_AUTOPILOT_PX4, mav.MAV_TYPE_QUADROTOR)
    assert pin.admit(1, 1) is Admit.OTHER_SYSTEM  # not a heartbeat: nothing learnt
    assert pin.admit(255, 190, (mav.MAV_AUTOPILOT_INVALID, mav.MAV_TYPE_GCS)) is Admit.OTHER_SYSTEM  # a GCS
    assert pin.admit(1, 2, px4) is Admit.OTHER_SYSTEM  # another component (a camera, say)
    assert pin.admit(1, 1, px4) is Admit.FOUND and pin.system == 1
    assert pin.admit(1, 1, px4) is Admit.ACCEPT and pin.admit(1, 1) is Admit.ACCEPT
    assert pin.admit(2, 1, px4) is Admit.OTHER_SYSTEM  # a second autopilot later never takes over


def test_a_configured_autopilot_is_never_relearnt():
    from services.px4 import mavlink as mav
    from services.px4_bridge.mavlink.link import Admit, AutopilotPin

    pin = AutopilotPin(3, component=1)
    assert pin.admit(1, 1, (mav.MAV_AUTOPILOT_PX4, mav.MAV_TYPE_QUADROTOR)) is Admit.OTHER_SYSTEM
    assert pin.admit(3, 1) is Admit.ACCEPT
