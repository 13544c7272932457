"""The uORB/CDR layer (services/px4_bridge/uorb): .msg parsing, RIHS01 type hashes reproduced
from the checked-in .msg files, XCDR1 layouts and round trips, strict errors on malformed input,
and samples captured from real PX4 SITL (v1.17.0-alpha1-755-g02e73e3b6f, SIH, Zenoh module)."""

from __future__ import annotations

import math
import random
import struct
import time

import msgspec
import pytest

from services.px4_bridge.uorb import (
    HEADER_LE,
    BadEncapsulation,
    BadKey,
    EncodeError,
    HashMismatch,
    MsgDefError,
    Registry,
    TruncatedPayload,
    UnknownType,
    UorbError,
    build_attachment,
    in_key,
    out_key,
    out_selector,
    parse_attachment,
    parse_key,
    parse_liveliness,
    parse_msg,
    type_hash,
)
from services.px4_bridge.uorb.msgdef import PRIMITIVES

REG = Registry.default()


# The hashes PX4 v1.17.0-alpha1-755-g02e73e3b6f advertises in its keys and liveliness tokens.
PX4_HASHES = {
    "FailsafeFlags": "ddcab52d172610c368dffcd0eb2c372dd5e64ca1b49b02afcdef19e2c494e69d",
    "OffboardControlMode": "e87463f252f320d2f197d1feadd643b8645e5ef53a2b158dccfdf11372e00f9f",
    "PositionSetpointTriplet": "e05aa5eb29374ce845899062b5810cc8487743bb95a976094821c1d0312e45aa",
    "SensorCombined": "e8bb561edb3106315085519255a844e4420677c58bb5dece8f7e3005f9e91d4c",
    "SensorGps": "0b0f92e680bbcad0c9d0e651868c0443b9d38fb8d50c21d4a8a532d3e90cf21a",
    "TrajectorySetpoint": "9a7deb0cb7db5e52b441169a284b90188c4efdf06b302d55cb1db33ca0358c1a",
    "VehicleAttitude": "9af74ac6c01335f3a8612e3579d4eaa89a9d81550d933ed057f5d6252dc7e50c",
    "VehicleAttitudeSetpoint": "1bf34f1b39335df0e67678885ffd21bfb08bb26f97eaf36a94e8fc5083d5c163",
    "VehicleCommand": "1f0ab537807e2e20e04826633ea2c52e5431bea8eb0187152ff23bd07f1dd30b",
    "VehicleCommandAck": "36038d69f9db90980fb8fe154f27f22dffed0c35e530b32413cf0456aa8a29e2",
    "VehicleLandDetected": "ced22fc1699e2a3746a1fa86aa4b5463b42f5b9c97e7913063365a04d8324901",
    "VehicleLocalPosition": "690ad535169297241c696494adbd98bbdc45566645026fe7963513a29a1bf144",
    "VehicleOdometry": "4295b96ad312084aa35c84bdcec65ba2f57eb4f6a293d57d52d95acbe99ff817",
    "VehicleStatus": "b98c704379561e2bfa2a83902bea00bb14357240659617df3a8be1e209747e97",
}


# Whole payloads as PX4 sent them (header, fields, then PX4's unzeroed buffer tail).
CAPTURED = {
    "sensor_combined": (
        "00010000c02d08000000000005e8ab3a1fc53f3b18759c3aa00f0000000000000ebfeabc676d6bbdb4dc1bc1a00f00000000"
        "00010000000022abbb7ac1550000b0160000277f000066c2b87a"
    ),
    "vehicle_attitude": (
        "0001000060481b000000000060481b0000000000e5ff7f3fe30ea2ba3ed22c3a2c339aba0000803f00000000000000000000"
        "000000000000f69c3004277f0000600000000000000022abbb7ac1550000b0160000"
    ),
    "vehicle_status": (
        "00010000006496000000000000000000000000000000000000000000010000000000000020cb000000000000040400047fe5"
        "fe7f7fc57e00000000010000000100000000000002070101010100000000000000000100000022abbb7ac1550000b0160000"
        "277f000066c2b87a"
    ),
    "failsafe_flags": (
        "0001000020be9400000000007ed57e007ed17e007e017e0038007a0044000400380000000000000008000000004000002000"
        "00001800280020303c00478500000000807f0000000000000000010100010100000000000000000000000000000030000000"
        "0000000022abbb7ac1550000b0160000277f000066c2b87a"
    ),
    "vehicle_local_position": (
        "00010000003b0b0000000000003b0b000000000000000000960ce1bab43553bb66a1163b0000000000000000010000000000"
        "000001000000b6ef08bc23cd45bc6a45ff3b09d6f83bb016a536c056e1b6010000000000fab501000000ac49ca3b4a7df1bc"
        "494b193e92d13bba77be503aeaa220ba00000000000000000fa1ec3c000000000000000000000000000000000000f87f0000"
        "00000000f87f0000c07f000000000ad7233c17b7d1380000000001000000180c703f0727bc40d1a27e403eeb484001000000"
        "0000807f0000807f0000807f0000807f0000807f"
    ),
    "vehicle_odometry": (
        "00010000003b0b0000000000003b0b000000000001000000960ce1bab43553bb66a1163bfbff7f3fb5853fba8f2a4a39acbe"
        "bbb901000000b6ef08bc23cd45bc6a45ff3b5d55a2bb1f5f9ebb902d66bbad16e13ead16e13e58490a4226a16c3cc7a06c3c"
        "61c1503a7e47fd407e47fd4069b01d410400000022abbb7ac1550000b0160000277f000066c2b87a"
    ),
    "position_setpoint_triplet": (
        "00010000c061290000000000c06129000000000000050000000000000000000000000000000000000000f87f000000000000"
        "f87f000000000000c07f0000a042000000000000000000000000000000000000004000000000000080bf000000000000c07f"
        "c06129000000000000050000000000000000000000000000000000000000f87f000000000000f87f000000000000c07f0000"
        "a042000000000000000000000000000000000000004000000000000080bf000000000000c07fc06129000000000000050000"
        "000000000000000000000000000000000000f87f000000000000f87f000000000000c07f0000a04200000000000000000000"
        "0000000000000000004000000000000080bf000000000000c07f"
    ),
    "vehicle_land_detected": (
        "00010000c0c7950000000000000101010101010000000101de9c3004277f0000580000000000000022abbb7ac1550000b016"
        "0000"
    ),
}


CAPTURED_TYPES = {
    "sensor_combined": "SensorCombined", "vehicle_attitude": "VehicleAttitude", "vehicle_status": "VehicleStatus",
    "failsafe_flags": "FailsafeFlags", "vehicle_local_position": "VehicleLocalPosition",
    "vehicle_odometry": "VehicleOdometry", "position_setpoint_triplet": "PositionSetpointTriplet",
    "vehicle_land_detected": "VehicleLandDetected",
}


SENSOR_KEY = ("0/fmu/out/sensor_combined/px4_msgs::msg::dds_::SensorCombined_/"
              "RIHS01_e8bb561edb3106315085519255a844e4420677c58bb5dece8f7e3005f9e91d4c")


SENSOR_ATTACHMENT = "3300000000000000c02d08000000000010aabbcc00000000000000000000000000"


TOKENS = [
    "@ros2_lv/0/67ffac9f8e25957df29e3f3767c12400/0/0/NN/%/%/px4_aabbcc00000000000000000000000000",
    "@ros2_lv/0/67ffac9f8e25957df29e3f3767c12400/0/11/MP/%/%/px4_aabbcc00000000000000000000000000/"
    "%fmu%out%vehicle_status/px4_msgs::msg::dds_::VehicleStatus_/"
    "RIHS01_b98c704379561e2bfa2a83902bea00bb14357240659617df3a8be1e209747e97/::,7:,:,:,,",
    "@ros2_lv/0/67ffac9f8e25957df29e3f3767c12400/0/11/MS/%/%/px4_aabbcc00000000000000000000000000/"
    "%fmu%in%vehicle_command/px4_msgs::msg::dds_::VehicleCommand_/"
    "RIHS01_1f0ab537807e2e20e04826633ea2c52e5431bea8eb0187152ff23bd07f1dd30b/::,7:,:,:,,",
]


def payload(topic: str) -> bytes:
    return bytes.fromhex("".join(CAPTURED[topic]))


def _same(a, b) -> bool:
    """Equal, NaN equal to NaN."""
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    return a == b


def _sample(c, rng):
    """A value for every field of codec ``c``'s type, exactly representable."""
    def value(type_):
        if type_ == "bool":
            return rng.random() < 0.5
        if type_.startswith("float"):
            return float(rng.randint(-2**20, 2**20)) / 64.0
        char, size, _ = PRIMITIVES[type_]
        lo, hi = (0, 2 ** (8 * size) - 1) if char.isupper() else (-(2 ** (8 * size - 1)), 2 ** (8 * size - 1) - 1)
        return rng.choice([lo, hi, rng.randint(lo, hi)])

    def build(defn):
        out = {}
        for f in defn.fields:
            make = (lambda f=f: value(f.type)) if f.primitive else (lambda f=f: build(REG.msgdef(f.type)))
            out[f.name] = make() if f.array is None else [make() for _ in range(f.array)]
        return out

    return build(c.defn)


@pytest.mark.parametrize("name", sorted(PX4_HASHES))
def test_hash_of_checked_in_msg_is_what_px4_advertises(name):
    assert REG.codec(name).hash == PX4_HASHES[name]
    assert REG.codec(name, PX4_HASHES[name]) is REG.codec(name)


def test_every_checked_in_msg_parses_and_lays_out():
    assert set(PX4_HASHES) - {"PositionSetpointTriplet"} < set(REG.types)
    for name in REG.types:
        c = REG.codec(name)
        assert c.size > 0 and len(c.hash) == 64


def test_hash_ignores_comments_constants_and_spacing_but_not_fields():
    a = parse_msg("T", "uint64 timestamp # us\nuint8 A = 3\nfloat32[3] v\n")
    b = parse_msg("T", "# header\nuint64\ttimestamp\n\nfloat32[3]   v   # comment\nbool B=true\n")
    assert type_hash(a) == type_hash(b)
    assert type_hash(a) != type_hash(parse_msg("T", "uint64 timestamp\nfloat32[4] v\n"))
    assert type_hash(a) != type_hash(parse_msg("T", "uint64 timestamp\nfloat64[3] v\n"))
    assert type_hash(a) != type_hash(parse_msg("T", "uint64 timestamp\nfloat32[3] w\n"))
    assert type_hash(a) != type_hash(parse_msg("U", "uint64 timestamp\nfloat32[3] v\n"))


def test_hash_of_a_nested_type_covers_the_nested_definition():
    inner = "uint64 timestamp\nfloat32 x\n"
    outer = "uint64 timestamp\nInner a\nInner[2] b\n"
    r1 = Registry.from_texts({"Inner": inner, "Outer": outer})
    r2 = Registry.from_texts({"Inner": inner + "float32 y\n", "Outer": outer})
    assert r1.codec("Outer").hash != r2.codec("Outer").hash
    with pytest.raises(UnknownType):
        type_hash(parse_msg("Outer", outer))


def test_hash_mismatch_is_a_typed_error():
    with pytest.raises(HashMismatch):
        REG.codec("VehicleStatus", "0" * 64)


def test_known_offsets():
    ocm = REG.codec("OffboardControlMode")
    assert ocm.offsets["timestamp"] == 0
    names = ["position", "velocity", "acceleration", "attitude", "body_rate", "thrust_and_torque", "direct_actuator"]
    assert [ocm.offsets[n] for n in names] == list(range(8, 15))
    assert ocm.size == 15
    vas = REG.codec("VehicleAttitudeSetpoint")
    assert (vas.offsets["yaw_sp_move_rate"], vas.offsets["q_d"], vas.offsets["thrust_body"]) == (8, 12, 28)
    assert vas.size == 40
    vc = REG.codec("VehicleCommand")
    want = {"timestamp": 0, "param1": 8, "param2": 12, "param3": 16, "param4": 20, "param5": 24, "param6": 32,
            "param7": 40, "command": 44, "target_system": 48, "target_component": 49, "source_system": 50,
            "source_component": 52, "confirmation": 54, "from_external": 55}
    assert {k: vc.offsets[k] for k in want} == want
    # an 8-byte field after a 1-byte one: aligned to 8 (XCDR1), not 4 (XCDR2)
    vs = REG.codec("VehicleStatus")
    assert vs.offsets["latest_disarming_reason"] == 26 and vs.offsets["nav_state_timestamp"] == 32


def test_encoded_bytes_at_the_known_offsets():
    raw = REG.codec("VehicleCommand").encode({
        "timestamp": 123, "param1": 1.5, "param5": 47.25, "param7": -2.0, "command": 400, "target_system": 7,
        "target_component": 1, "source_system": 255, "source_component": 190, "confirmation": 3,
        "from_external": True})
    assert raw[:4] == HEADER_LE == b"\x00\x01\x00\x00"
    body = raw[4:]
    assert len(body) == 56
    assert struct.unpack_from("<Q", body, 0)[0] == 123
    assert struct.unpack_from("<f", body, 8)[0] == 1.5
    assert struct.unpack_from("<d", body, 24)[0] == 47.25
    assert struct.unpack_from("<f", body, 40)[0] == -2.0
    assert struct.unpack_from("<I", body, 44)[0] == 400
    assert tuple(body[48:51]) == (7, 1, 255)
    assert struct.unpack_from("<H", body, 52)[0] == 190
    assert tuple(body[54:56]) == (3, 1)
    ocm = REG.codec("OffboardControlMode").encode({"timestamp": 5, "attitude": True})
    assert ocm[4:] == struct.pack("<Q", 5) + bytes([0, 0, 0, 1, 0, 0, 0])


@pytest.mark.parametrize("topic", sorted(CAPTURED))
def test_captured_sample_decodes_with_padding_after_the_fields(topic):
    c = REG.codec(CAPTURED_TYPES[topic])
    raw = payload(topic)
    assert len(raw) >= 4 + c.size  # PX4 sends its whole buffer (uORB size + 28), often more than the fields
    msg = c.decode(raw)
    assert msg["timestamp"] > 0
    assert _same(c.decode(raw[: 4 + c.size]), msg)
    assert _same(c.decode(c.encode(msg)), msg)


def test_captured_values_are_physical():
    sc = REG.codec("SensorCombined").decode(payload("sensor_combined"))
    assert 9.0 < math.dist(sc["accelerometer_m_s2"], (0, 0, 0)) < 10.6  # gravity, at rest
    assert sc["accelerometer_m_s2"][2] < -9.0  # FRD: z down, specific force up
    assert sc["gyro_integral_dt"] == 4000  # 250 Hz
    att = REG.codec("VehicleAttitude").decode(payload("vehicle_attitude"))
    assert math.isclose(math.hypot(*att["q"]), 1.0, abs_tol=1e-5)
    st = REG.codec("VehicleStatus").decode(payload("vehicle_status"))
    assert (st["arming_state"], st["system_id"], st["component_id"], st["vehicle_type"]) == (1, 7, 1, 1)
    assert st["nav_state"] == st["nav_state_display"] == 4  # Hold, disarmed on the ground
    ff = REG.codec("FailsafeFlags").decode(payload("failsafe_flags"))
    assert ff["mode_req_offboard_signal"] == 1 << 14  # NAVIGATION_STATE_OFFBOARD
    assert ff["mode_req_mission"] == 1 << 3  # NAVIGATION_STATE_AUTO_MISSION
    assert ff["auto_mission_missing"] and ff["offboard_control_signal_lost"]
    lp = REG.codec("VehicleLocalPosition").decode(payload("vehicle_local_position"))
    od = REG.codec("VehicleOdometry").decode(payload("vehicle_odometry"))
    assert lp["timestamp"] == od["timestamp"]  # published from the same EKF2 step
    assert [lp["x"], lp["y"], lp["z"]] == od["position"]
    assert [lp["vx"], lp["vy"], lp["vz"]] == od["velocity"]
    assert od["pose_frame"] == od["velocity_frame"] == 1  # NED
    psp = REG.codec("PositionSetpointTriplet").decode(payload("position_setpoint_triplet"))
    assert psp["current"]["type"] == 5 and psp["current"]["acceptance_radius"] == 2.0  # IDLE
    ld = REG.codec("VehicleLandDetected").decode(payload("vehicle_land_detected"))
    assert ld["landed"] and not ld["freefall"]


@pytest.mark.parametrize("name", REG.types)
def test_round_trip_dict_and_struct(name):
    c = REG.codec(name)
    rng = random.Random(name)
    for _ in range(20):
        msg = _sample(c, rng)
        raw = c.encode(msg)
        assert len(raw) == 4 + c.size
        assert c.decode(raw) == msg
        s = c.decode_struct(raw)
        assert isinstance(s, c.struct_type)
        assert msgspec.to_builtins(s) == msg
        assert c.encode(s) == raw  # a msgspec Struct encodes like its dict
        assert c.decode(bytearray(raw) + b"\xaa" * 40) == msg  # trailing padding ignored
        assert c.decode(memoryview(raw)) == msg


def test_missing_fields_are_zero():
    c = REG.codec("TrajectorySetpoint")
    msg = c.decode(c.encode({"position": [1.0, 2.0, 3.0]}))
    assert msg["timestamp"] == 0 and msg["velocity"] == [0.0, 0.0, 0.0] and msg["yaw"] == 0.0
    assert msg["position"] == [1.0, 2.0, 3.0]
    assert c.decode(c.encode({})) == c.decode(HEADER_LE + bytes(c.size))


def test_nan_passes_through():
    c = REG.codec("TrajectorySetpoint")
    msg = c.decode(c.encode({"position": [math.nan, 0.0, -5.0], "yaw": math.inf}))
    assert math.isnan(msg["position"][0]) and msg["position"][2] == -5.0 and msg["yaw"] == math.inf


def test_big_endian_payload_decodes():
    c = REG.codec("VehicleAttitudeSetpoint")
    body = struct.pack(">Qf4f3f", 9, 0.5, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, -0.5)
    msg = c.decode(b"\x00\x00\x00\x00" + body)
    assert msg == {"timestamp": 9, "yaw_sp_move_rate": 0.5, "q_d": [1.0, 0.0, 0.0, 0.0],
                   "thrust_body": [0.0, 0.0, -0.5]}


@pytest.mark.parametrize("raw, exc", [
    (b"", BadEncapsulation),
    (b"\x00\x01\x00", BadEncapsulation),
    (b"\x00\x07\x00\x00" + bytes(64), BadEncapsulation),  # XCDR2 (PLAIN_CDR2 LE)
    (b"\x00\x03\x00\x00" + bytes(64), BadEncapsulation),  # PL_CDR LE
    (b"\x01\x01\x00\x00" + bytes(64), BadEncapsulation),
    (b"\x00\x01\x00\x00", TruncatedPayload),
    (b"\x00\x01\x00\x00" + bytes(47), TruncatedPayload),  # SensorCombined needs 48
    (None, BadEncapsulation),
    ("00010000", BadEncapsulation),
    (12345, BadEncapsulation),
])
def test_malformed_payload_rejected(raw, exc):
    c = REG.codec("SensorCombined")
    with pytest.raises(exc):
        c.decode(raw)
    with pytest.raises(UorbError):
        c.decode_struct(raw)


def test_every_truncation_of_a_real_sample_is_rejected():
    raw = payload("vehicle_local_position")
    c = REG.codec("VehicleLocalPosition")
    for n in range(4 + c.size):
        with pytest.raises((BadEncapsulation, TruncatedPayload)):
            c.decode(raw[:n])


def test_garbage_never_raises_anything_but_uorb_errors():
    rng = random.Random(7)
    codecs = [REG.codec(n) for n in REG.types]
    for _ in range(3000):
        c = rng.choice(codecs)
        n = rng.randint(0, 4 + c.size + 8)
        raw = bytes(rng.getrandbits(8) for _ in range(n))
        if rng.random() < 0.7 and n >= 2:
            raw = b"\x00\x01" + raw[2:]
        try:
            msg = c.decode(raw)
        except UorbError:
            continue
        assert isinstance(msg, dict)


@pytest.mark.parametrize("value", [
    {"bogus": 1},
    {"q_d": [1.0, 0.0, 0.0]},  # 3 of 4
    {"q_d": 1.0},
    {"q_d": "abcd"},
    {"thrust_body": [0.0, 0.0, "x"]},
    {"timestamp": -1},
    {"timestamp": 2**64},
    {"timestamp": 1.5},
    {"yaw_sp_move_rate": "fast"},
    {"yaw_sp_move_rate": 1e300},  # beyond float32
])
def test_bad_values_rejected(value):
    with pytest.raises(EncodeError):
        REG.codec("VehicleAttitudeSetpoint").encode(value)


def test_bad_bool_and_int_ranges_rejected():
    c = REG.codec("VehicleCommand")
    for bad in ({"target_system": 256}, {"target_system": -1}, {"source_component": 70000},
                {"from_external": "yes"}, {"from_external": 0.5}):
        with pytest.raises(EncodeError):
            c.encode(bad)
    assert c.decode(c.encode({"from_external": 1}))["from_external"] is True


@pytest.mark.parametrize("text", [
    "string name\n",
    "float32[] values\n",
    "float32[<=4] values\n",
    "float32[0] values\n",
    "uint64 timestamp\nuint64 timestamp\n",
    "uint64\n",
    "uint64 2bad\n",
    "# only a comment\n",
    "uint8 A = nope\n",
])
def test_bad_msg_text_rejected(text):
    with pytest.raises(MsgDefError):
        parse_msg("T", text)


def test_unknown_types_and_recursion():
    with pytest.raises(UnknownType):
        REG.codec("NoSuchMessage")
    with pytest.raises(UnknownType):
        Registry.from_texts({"Outer": "Missing m\n"}).codec("Outer")
    with pytest.raises(MsgDefError):
        Registry.from_texts({"Loop": "uint64 timestamp\nLoop inner\n"}).codec("Loop")


def test_constants_and_topics_from_the_msg():
    vs = REG.msgdef("VehicleStatus")
    assert vs.constants["NAVIGATION_STATE_OFFBOARD"] == 14 and vs.constants["ARMING_STATE_ARMED"] == 2
    assert REG.msgdef("VehicleCommand").constants["VEHICLE_CMD_COMPONENT_ARM_DISARM"] == 400
    assert REG.type_for_topic("vehicle_mocap_odometry") == "VehicleOdometry"
    assert REG.type_for_topic("sensor_combined") == "SensorCombined"
    with pytest.raises(UnknownType):
        REG.type_for_topic("no_such_topic")


def test_parse_and_build_keys():
    k = parse_key(SENSOR_KEY)
    assert (k.direction, k.topic, k.type_name) == ("out", "sensor_combined", "SensorCombined")
    assert (k.domain, k.namespace) == (0, "")
    assert k.hash == PX4_HASHES["SensorCombined"] and k.key == SENSOR_KEY
    assert out_key("sensor_combined", "SensorCombined", k.hash) == SENSOR_KEY
    ik = in_key("vehicle_command", "VehicleCommand", PX4_HASHES["VehicleCommand"])
    assert ik == ("0/fmu/in/vehicle_command/px4_msgs::msg::dds_::VehicleCommand_/RIHS01_"
                  + PX4_HASHES["VehicleCommand"])
    assert parse_key(ik).direction == "in"
    assert parse_key(in_key("vehicle_command", "VehicleCommand", "a" * 64, namespace="uav1")).namespace == "uav1"
    assert out_selector("vehicle_status") == "0/fmu/out/vehicle_status/*/*"


@pytest.mark.parametrize("key", [
    "", "0/fmu/out/sensor_combined", SENSOR_KEY.replace("RIHS01_", "RIHS02_"), SENSOR_KEY[:-1],
    SENSOR_KEY.replace("/out/", "/sideways/"), SENSOR_KEY.replace("px4_msgs::", "std_msgs::"),
    SENSOR_KEY.replace("0/fmu", "x/fmu"), SENSOR_KEY.replace("sensor_combined", "Sensor-Combined", 1),
    "@ros2_lv/0/abc",
])
def test_bad_keys_rejected(key):
    with pytest.raises(BadKey):
        parse_key(key)


@pytest.mark.parametrize("args", [("Bad Topic", "T", "a" * 64), ("t", "T", "xyz"), ("t", "T", "A" * 64),
                                  ("t", "not a type", "a" * 64)])
def test_build_key_rejects_bad_parts(args):
    with pytest.raises(BadKey):
        in_key(*args)


def test_topic_key_rejects_bad_direction():
    from services.px4_bridge.uorb.keys import topic_key

    with pytest.raises(BadKey):
        topic_key("up", "t", "T", "a" * 64)


def test_parse_liveliness_tokens():
    node, pub, sub = (parse_liveliness(t) for t in TOKENS)
    assert node.kind == "NN" and node.node == "px4_aabbcc00000000000000000000000000" and node.topic == ""
    with pytest.raises(BadKey):
        node.topic_key()
    assert (pub.kind, pub.direction, pub.topic, pub.type_name) == ("MP", "out", "vehicle_status", "VehicleStatus")
    assert pub.hash == PX4_HASHES["VehicleStatus"] and pub.qos == "::,7:,:,:,,"
    assert (sub.kind, sub.direction, sub.topic) == ("MS", "in", "vehicle_command")
    assert sub.topic_key().key == in_key("vehicle_command", "VehicleCommand", PX4_HASHES["VehicleCommand"])
    assert REG.codec(sub.type_name, sub.hash).name == "VehicleCommand"
    for bad in ("", "@ros2_lv/x", TOKENS[1].replace("%fmu%out%", "%fmu%"), TOKENS[2][:200], None):
        with pytest.raises(BadKey):
            parse_liveliness(bad)


def test_attachment():
    a = parse_attachment(bytes.fromhex(SENSOR_ATTACHMENT))
    assert a.sequence == 51 and a.timestamp == 536000 and len(a.gid) == 16 and a.gid[:3] == b"\xaa\xbb\xcc"
    sc = REG.codec("SensorCombined").decode(payload("sensor_combined"))
    assert a.timestamp == sc["timestamp"]  # PX4's boot clock, microseconds
    raw = build_attachment(a.sequence, a.timestamp, a.gid)
    assert raw.hex() == SENSOR_ATTACHMENT and len(raw) == 33
    for bad in (b"", bytes(16), bytes.fromhex(SENSOR_ATTACHMENT)[:-1], None):
        with pytest.raises(BadKey):
            parse_attachment(bad)


def test_decode_is_fast_enough():
    """Far above the ~1000 msgs/s the bridge needs (a loose bound for a shared 2-core machine)."""
    raw = payload("vehicle_local_position")
    c = REG.codec("VehicleLocalPosition")
    n = 5000
    t0 = time.perf_counter()
    for _ in range(n):
        c.decode(raw)
    rate = n / (time.perf_counter() - t0)
    assert rate > 5000, f"{rate:.0f} decodes/s"
