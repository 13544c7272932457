"""The uORB receive and send paths without sessions (services/px4_bridge/uorb/inbound.py,
outbound.py): PX4's samples into the stack's messages, bad input counted, PX4's clock, and the
setpoints and commands as PX4's own offboard topics, decoded back with the same codec."""

from __future__ import annotations

import math

import pytest

from schemas.enums import LandedState
from services.px4 import mavlink as mav
from services.px4_bridge.commands import Send
from services.px4_bridge.gate import AttitudeCommand, PositionCommand
from services.px4_bridge.uorb import Registry, build_attachment, out_key
from services.px4_bridge.uorb.inbound import Inbound
from services.px4_bridge.uorb.outbound import UorbOutbound

REG = Registry.default()


GID = bytes(16)


def key(topic: str, type_name: str, hash_: str | None = None) -> str:
    return out_key(topic, type_name, hash_ or REG.codec(type_name).hash)


class Rx:
    def __init__(self) -> None:
        self.rx = Inbound(registry=REG)
        self.out: list[tuple[str, object]] = []
        self.seq = 0

    def put(self, topic: str, type_name: str, rx_us: int = 1_000_000_000, key_hash: str | None = None,
            raw: bytes | None = None, **fields):
        self.seq += 1
        payload = raw if raw is not None else REG.codec(type_name).encode(fields)
        att = build_attachment(self.seq, fields.get("timestamp", 0), GID)
        return self.rx.sample(key(topic, type_name, key_hash), payload, att, rx_us,
                              lambda name, msg: self.out.append((name, msg)))

    def published(self, name: str) -> list:
        return [m for n, m in self.out if n == name]


def test_sensor_combined_becomes_an_imu_sample_with_its_interval_and_no_duplicates():
    r = Rx()
    for t in (1_000_000, 1_004_000, 1_004_000, 1_100_000):
        r.put("sensor_combined", "SensorCombined", timestamp=t, gyro_rad=(0.1, 0.2, 0.3),
              accelerometer_m_s2=(0.0, 0.0, -9.8), accelerometer_clipping=4)
    imu = r.published("imu")
    assert [m.t_us for m in imu] == [1_000_000, 1_004_000, 1_100_000]
    assert [round(m.accel_dt_s, 6) for m in imu] == [0.004, 0.004, 0.096]  # first: nominal; integral dt 0: measured
    assert imu[0].gyro_rad_s == pytest.approx((0.1, 0.2, 0.3)) and imu[0].accel_clipping == 4
    assert r.rx.imu_timing.duplicates == 1 and r.rx.imu_timing.gaps == 1


def test_a_new_baro_calibration_moves_the_altimeter_reset_counter():
    r = Rx()
    for t, alt, cal in ((1, 490.0, 0), (2, 490.5, 0), (3, 489.0, 1)):
        r.put("vehicle_air_data", "VehicleAirData", timestamp=t, timestamp_sample=t, baro_alt_meter=alt,
              calibration_count=cal)
    baro = r.published("baro")
    assert [b.reset_counter for b in baro] == [0, 0, 1]
    assert baro[1].z_ned_m == pytest.approx(-0.5) and baro[0].pressure_alt_amsl_m == 490.0


def test_status_and_land_detected_give_the_vehicle_state_in_mavlink_terms():
    r = Rx()
    ev = r.put("vehicle_status", "VehicleStatus", timestamp=5, arming_state=2, nav_state=14, system_id=2,
               pre_flight_checks_pass=True)
    st = r.rx.state
    assert [e.kind for e in ev] == ["status"] and st.armed and st.system_id == 2 and st.prearm_ok
    assert st.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED and st.custom_mode == 0x00060000  # OFFBOARD
    assert st.landed_state == LandedState.ON_GROUND and st.system_status == mav.MAV_STATE_ACTIVE
    ev = r.put("vehicle_land_detected", "VehicleLandDetected", timestamp=6, landed=False)
    assert [e.kind for e in ev] == ["status"] and st.landed_state == LandedState.IN_AIR
    ev = r.put("vehicle_status", "VehicleStatus", timestamp=7, arming_state=2, nav_state=18, system_id=2,
               failsafe=True)
    assert st.landed_state == LandedState.LANDING and st.system_status == mav.MAV_STATE_CRITICAL
    ev = r.put("vehicle_status", "VehicleStatus", timestamp=8, arming_state=2, nav_state=18, system_id=2,
               failsafe=True)
    assert [e.kind for e in ev] == ["heartbeat"]  # nothing changed: the transactions still see it


def test_only_acks_addressed_to_us_answer_a_command():
    r = Rx()
    ev = r.put("vehicle_command_ack", "VehicleCommandAck", timestamp=1, command=400, result=1,
               target_system=245, target_component=190)
    assert [(e.kind, e.command, e.result) for e in ev] == [("ack", 400, 1)]
    assert r.published("command_ack")[0].result_name == "TEMPORARILY_REJECTED"
    assert r.put("vehicle_command_ack", "VehicleCommandAck", timestamp=2, command=211, result=0,
                 target_system=17, target_component=3) == []
    assert r.rx.stats["acks_other"] == 1


def test_ground_truth_from_sih_with_its_ground_contact():
    r = Rx()
    r.put("vehicle_attitude_groundtruth", "VehicleAttitude", timestamp=1, q=(-1.0, 0.0, 0.0, 0.0))
    r.put("vehicle_local_position_groundtruth", "VehicleLocalPosition", timestamp=1, x=1.0, y=2.0, z=1e-4,
          vx=1e-8, vy=-1e-8, vz=0.0)
    r.put("vehicle_local_position_groundtruth", "VehicleLocalPosition", timestamp=2, x=1.0, y=2.0, z=-3.0, vz=-0.5)
    g0, g1 = r.published("ground_truth")
    assert g0.on_ground and not g1.on_ground
    assert g0.q_wxyz == (1.0, -0.0, -0.0, -0.0) and g0.position_ned_m == pytest.approx((1.0, 2.0, 1e-4))


def test_bad_input_is_counted_by_kind_and_never_published():
    r = Rx()
    assert r.put("sensor_combined", "SensorCombined", raw=b"\x00\x01\x00\x00\x00") == []  # truncated
    assert r.put("sensor_combined", "SensorCombined", raw=b"\x07\x07\x00\x00" + bytes(80)) == []  # not CDR
    assert r.put("sensor_combined", "SensorCombined", key_hash="ab" * 32, timestamp=1) == []  # another version
    assert r.put("sensor_combined", "VehicleStatus", timestamp=1) == []  # a type on the wrong topic
    assert r.put("vehicle_odometry", "VehicleOdometry", timestamp=1) == []  # a topic we do not read
    assert r.rx.sample("0/fmu/out/x", b"", None, 1, lambda *_: None) == []
    s = r.rx.stats
    assert (s["malformed"], s["hash_mismatch"], s["unknown_type"], s["unused_topic"], s["bad_key"]) == (2, 1, 1, 1, 1)
    assert r.out == [] and s["samples"] == 0
    assert any("RIHS01_" + "ab" * 32 in why for why in r.rx.refused.values())
    assert not any("vehicle_odometry" in k for k in r.rx.refused)  # unused: counted, not worth a warning


def test_setpoints_and_commands_become_px4s_offboard_topics():
    tx = UorbOutbound(REG, source_system=245, source_component=190)
    (t1, p1), (t2, p2) = tx.attitude(AttitudeCommand(7, (1.0, 0.0, 0.0, 0.0), 0.6, None, (0.0, 0.0, 0.3)), 1234)
    assert (t1, t2) == ("offboard_control_mode", "vehicle_attitude_setpoint")
    ocm, att = REG.codec("OffboardControlMode").decode(p1), REG.codec("VehicleAttitudeSetpoint").decode(p2)
    assert ocm["attitude"] and not (ocm["position"] or ocm["body_rate"]) and ocm["timestamp"] == 1234
    assert att["thrust_body"] == pytest.approx([0, 0, -0.6]) and att["yaw_sp_move_rate"] == pytest.approx(0.3)
    (_, p1), (_, p2) = tx.position(PositionCommand(7, (1.0, 2.0, -3.0), 0.5, (None, None, -1.0)), 1234)
    ocm, traj = REG.codec("OffboardControlMode").decode(p1), REG.codec("TrajectorySetpoint").decode(p2)
    assert ocm["position"] and ocm["velocity"] and not ocm["attitude"]
    assert math.isnan(traj["velocity"][0]) and traj["velocity"][2] == -1.0 and traj["position"] == [1.0, 2.0, -3.0]
    topic, payload = tx.command(Send("command_long", command=176, params=(1.0, 6.0, 0, 0, 0, 0, 0), confirmation=2),
                                target_system=2, px4_us=99)
    cmd = REG.codec("VehicleCommand").decode(payload)
    assert topic == "vehicle_command" and cmd["command"] == 176 and cmd["param2"] == 6.0
    assert (cmd["target_system"], cmd["target_component"], cmd["source_system"], cmd["source_component"]) \
        == (2, 1, 245, 190)
    assert cmd["confirmation"] == 2 and cmd["from_external"]
    assert tx.command(Send("param_request_read", param_name="X"), 2, 99) is None
    assert tx.command(Send("request_heartbeat"), 2, 99) is None


def test_lost_samples_are_counted_per_publisher_even_when_px4_gives_them_one_gid():
    r = Rx()
    for seq, topic in ((1, "a"), (1, "b"), (2, "a"), (2, "b"), (5, "a"), (3, "b")):
        tname = "sensor_combined" if topic == "a" else "vehicle_attitude"
        type_name = "SensorCombined" if topic == "a" else "VehicleAttitude"
        payload = REG.codec(type_name).encode({"timestamp": seq * 4000})
        r.rx.sample(key(tname, type_name), payload, build_attachment(seq, seq * 4000, GID), 1, lambda *_: None)
    assert r.rx.stats["seq_gaps"] == 2  # 3 and 4 of sensor_combined


def test_the_gps_fix_becomes_a_gps_sample_only_in_3d():
    r = Rx()
    fix = {"timestamp": 9, "timestamp_sample": 8, "latitude_deg": 47.397745, "longitude_deg": 8.545595,
           "altitude_msl_m": 491.3, "eph": 0.9, "epv": 1.78, "s_variance_m_s": 0.0, "vel_m_s": 0.086,
           "cog_rad": 1.0, "satellites_used": 10}
    r.put("vehicle_gps_position", "SensorGps", fix_type=2, **fix)
    r.put("vehicle_gps_position", "SensorGps", fix_type=3, **fix)
    (g,) = r.published("gps")
    assert (g.t_us, g.fix_type, g.satellites) == (8, 3, 10)
    assert (g.lat_deg, g.lon_deg, g.alt_msl_m) == pytest.approx((47.397745, 8.545595, 491.3))
    assert g.h_acc_m == pytest.approx(0.9) and math.isnan(g.vel_acc_m_s)  # 0: unknown
