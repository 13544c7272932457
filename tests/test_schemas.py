"""The contract: every message round-trips, has a JSON Schema, and bad payloads are DecodeErrors."""

from __future__ import annotations

import json
import math

import msgspec
import pytest

from schemas import ALL_MESSAGES, DecodeError, decode, encode, keys
from schemas.jsonschema import json_schema, write_all
from schemas.messages import AttitudeSetpoint, ImuSample, Message, VehicleStatus


def _example(schema: type[Message]) -> Message:
    """Fill required fields with plausible values derived from their annotations."""
    kwargs = {}
    for f in msgspec.structs.fields(schema):
        if f.required:
            t = str(f.type)
            if "tuple" in t:
                kwargs[f.name] = tuple(0.5 for _ in range(t.count("float")))
            elif "bool" in t:
                kwargs[f.name] = True
            elif "str" in t:
                kwargs[f.name] = "x"
            elif "int" in t:
                kwargs[f.name] = 3
            else:
                kwargs[f.name] = 1.25
    return schema(seq=7, t_us=123_456, pub_us=1_700_000_000_000_000, **kwargs)


@pytest.mark.parametrize("schema", ALL_MESSAGES, ids=lambda s: s.__name__)
def test_every_message_round_trips_and_has_the_header(schema):
    msg = _example(schema)
    back = decode(schema, encode(msg))
    assert encode(back) == encode(msg)  # byte equality also holds for NaN defaults
    assert type(back) is schema
    assert (back.seq, back.t_us, back.pub_us) == (7, 123_456, 1_700_000_000_000_000)


@pytest.mark.parametrize("schema", ALL_MESSAGES, ids=lambda s: s.__name__)
def test_every_message_has_a_json_schema_naming_its_fields(schema):
    doc = json_schema(schema)
    assert doc["title"] == schema.__name__
    body = doc["$defs"][schema.__name__]
    for f in msgspec.structs.fields(schema):
        assert f.name in body["properties"]
    json.dumps(doc)  # serialisable


def test_write_all_writes_one_file_per_message(tmp_path):
    paths = write_all(tmp_path)
    assert {p.stem for p in paths} == {s.__name__ for s in ALL_MESSAGES}


def test_truncated_payload_is_a_decode_error_with_the_schema_named():
    raw = encode(_example(ImuSample))
    with pytest.raises(DecodeError, match="ImuSample"):
        decode(ImuSample, raw[: len(raw) // 2])


def test_wrong_schema_is_a_decode_error():
    raw = encode(_example(VehicleStatus))
    with pytest.raises(DecodeError, match="ImuSample"):
        decode(ImuSample, raw)


@pytest.mark.parametrize("payload", [b"", b"\xc1", b"\xff" * 40, b"not msgpack at all", b"\x93\x01\x02"])
def test_garbage_is_a_decode_error(payload):
    with pytest.raises(DecodeError):
        decode(ImuSample, payload)


def test_wrong_field_type_is_rejected():
    bad = msgspec.msgpack.encode({"accel_m_s2": [0, 0, "down"], "gyro_rad_s": [0, 0, 0],
                                  "accel_dt_s": 0.004, "gyro_dt_s": 0.004})
    with pytest.raises(DecodeError, match="accel_m_s2"):
        decode(ImuSample, bad)


def test_non_finite_values_survive_the_wire_for_the_bridge_to_reject():
    sp = AttitudeSetpoint(q_wxyz=(1.0, 0.0, 0.0, 0.0), thrust=float("nan"))
    assert math.isnan(decode(AttitudeSetpoint, encode(sp)).thrust)


def test_keys_are_namespaced_per_vehicle():
    assert keys.IMU.key("1") == "uav/1/sensors/imu"
    assert keys.IMU.key("uav2") == "uav/uav2/sensors/imu"
    assert keys.liveliness_key("7", "sim") == "uav/7/alive/sim"
    assert keys.health_key("7", "sim") == "uav/7/health/sim"
    assert len({t.suffix for t in keys.TOPICS}) == len(keys.TOPICS)


@pytest.mark.parametrize("bad", ["", "a/b", "*", "x y", "**"])
def test_bad_vehicle_ids_are_refused(bad):
    with pytest.raises(ValueError, match="vehicle id"):
        keys.IMU.key(bad)


def test_markdown_table_lists_every_topic():
    table = keys.markdown_table("1")
    for t in keys.TOPICS:
        assert f"`uav/1/{t.suffix}`" in table
        assert t.schema.__name__ in table
