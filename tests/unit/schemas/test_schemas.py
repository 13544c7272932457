"""The contract: every message round-trips, has a JSON Schema, and bad payloads are DecodeErrors."""

from __future__ import annotations

import ast
import json
import math

import msgspec
import pytest

from harness.processes import ROOT
from schemas import ALL_MESSAGES, DecodeError, decode, encode, keys
from schemas.enums import LandedState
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


# The services that own or read keys, by the file that declares their publishers and subscribers.
_SERVICE_FILES = {
    "px4_bridge": "services/px4_bridge/mavlink/bridge.py",
    "estimator": "services/estimator/app.py",
    "controller": "services/controller/app.py",
    "sim": "services/sim/app.py",
}


_CLI_CALLS = {"observer": "_status", "operator": "_cmd"}  # the tools' functions, by their identity


def _declared(tree: ast.AST) -> dict[str, set[str]]:
    """``{"publisher"|"subscribe"|"queryable"|"query": {topic names}}`` from calls like
    ``svc.publisher(keys.IMU)``, ``svc.subscribe_raw(svc.key(keys.X), ...)``."""
    out: dict[str, set[str]] = {"publisher": set(), "subscribe": set(), "queryable": set(), "query": set()}
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.args):
            continue
        verb = "subscribe" if node.func.attr == "subscribe_raw" else node.func.attr
        if verb not in out:
            continue
        arg = node.args[0]
        if isinstance(arg, ast.Call) and isinstance(arg.func, ast.Attribute) and arg.func.attr == "key" and arg.args:
            arg = arg.args[0]
        if isinstance(arg, ast.Attribute) and isinstance(arg.value, ast.Name) and arg.value.id == "keys":
            out[verb].add(getattr(keys, arg.attr).name)
    return out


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


def test_every_keys_schema_is_one_of_all_messages():
    used = {t.schema for t in keys.TOPICS} | {t.reply for t in keys.TOPICS if t.reply is not None}
    assert used <= set(ALL_MESSAGES), used - set(ALL_MESSAGES)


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


def test_the_readmes_key_table_is_the_generated_one():
    readme = (ROOT / "README.md").read_text()
    assert keys.markdown_table() in readme, "regenerate it: flightstack keys --markdown"


def test_the_key_tables_owners_and_readers_are_what_the_services_declare():
    root = ROOT
    who: dict[str, dict[str, set[str]]] = {
        name: _declared(ast.parse((root / path).read_text())) for name, path in _SERVICE_FILES.items()}
    tools = ast.parse((root / "services/cli/tools.py").read_text())
    for identity, fn in _CLI_CALLS.items():
        node = next(n for n in ast.walk(tools) if isinstance(n, ast.FunctionDef) and n.name == fn)
        who[identity] = _declared(node)
    for t in keys.TOPICS:
        if t is keys.SERVICE_STATUS:
            continue  # every service's runtime publishes its own health
        pub, sub = ("queryable", "query") if t.kind == "query" else ("publisher", "subscribe")
        owners = {n for n, d in who.items() if t.name in d[pub]}
        readers = {n for n, d in who.items() if t.name in d[sub]}
        assert owners == set(t.owners), (t.name, "owners", owners)
        if t.kind == "query":
            # who may ask: the code's askers, and the operator on any command key (by hand)
            assert readers <= set(t.readers) <= readers | {keys.OPERATOR}, (t.name, "askers", readers)
        else:
            assert readers == set(t.readers), (t.name, "readers", readers)
    assert keys.SERVICE_STATUS.name in who["observer"]["subscribe"]


def test_the_uorb_bridge_owns_and_reads_what_the_mavlink_bridge_does():
    """Over uORB the bridge is the same px4_bridge in the key table: the same setpoints and
    command queries in, a subset of its keys out (no status texts over uORB)."""
    from services.px4_bridge.uorb import bridge as uorb_bridge

    root = ROOT
    mavlink = _declared(ast.parse((root / _SERVICE_FILES["px4_bridge"]).read_text()))
    uorb = _declared(ast.parse((root / "services/px4_bridge/uorb/bridge.py").read_text()))
    assert uorb["subscribe"] == mavlink["subscribe"] and uorb["queryable"] == mavlink["queryable"]
    published = {t.name for t in uorb_bridge._PUBLISHED.values()} | uorb["publisher"]
    assert {keys.IMU.name, keys.GPS.name} <= published <= mavlink["publisher"], published - mavlink["publisher"]


def test_the_access_control_owners_are_the_key_tables():
    from services.runtime import security

    for t in keys.TOPICS:
        if t is not keys.SERVICE_STATUS:
            assert security.OWNERS[t.name] == t.owners
        if t.kind == "query":
            assert security.COMMAND_ASKERS[t.name] == t.readers


def test_the_contracts_enums_are_mavlinks_and_px4s_numbers():
    from pymavlink.dialects.v20 import common as mavlink

    from schemas.enums import LandedState, NavState
    from services.px4 import modes as px4_modes

    for s in LandedState:
        assert getattr(mavlink, f"MAV_LANDED_STATE_{s.name}") == s.value
    assert px4_modes.NAV_STATE_NAMES[NavState.OFFBOARD] == "OFFBOARD" and NavState.OFFBOARD == 14
    assert LandedState.of(7) is LandedState.UNDEFINED and LandedState.of(2) is LandedState.IN_AIR
    # the base-mode flags written out for the pymavlink-free controller are common.xml's
    flags = [n for n in dir(px4_modes) if n.startswith("MAV_MODE_FLAG_")]
    assert len(flags) == 6
    for name in flags:
        assert getattr(px4_modes, name) == getattr(mavlink, name), name
    # every nav_state constant by name is NavState's number (one table)
    for name in dir(px4_modes):
        if name.startswith("NAV_") and isinstance(getattr(px4_modes, name), int) and name != "NAV_EXTERNAL1":
            assert getattr(px4_modes, name) is NavState[name[len("NAV_"):]], name


def test_a_landed_state_the_contract_does_not_know_is_refused_on_decode():
    ok = encode(VehicleStatus(link_up=True, landed_state=LandedState.IN_AIR))
    assert decode(VehicleStatus, ok).landed_state is LandedState.IN_AIR
    bad = encode(VehicleStatus(link_up=True, landed_state=9))  # type: ignore[arg-type]
    with pytest.raises(DecodeError, match="landed_state"):
        decode(VehicleStatus, bad)


def test_the_pure_sequencer_needs_no_mavlink():
    import subprocess
    import sys

    code = "import sys, services.controller.sequencer; print('pymavlink' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_seq_gaps_counts_the_gap_in_each_publishers_numbering():
    from schemas.messages import SeqGaps

    g = SeqGaps()
    assert g.update(57) == 0  # the first message heard: nothing known lost
    assert g.update(58) == 0 and g.update(62) == 3
    assert g.update(62) == 0 and g.update(1) == 0  # a repeat; a restarted publisher
    assert g.update(5, "other") == 0 and g.update(7, "other") == 1  # each stream on its own
    assert (g.gaps, g.received) == (4, 7)
    few = SeqGaps(max_streams=1)
    few.update(1, "a")
    assert few.update(1, "b") == 0 and few.update(9, "b") == 0  # beyond the bound: never counted
    assert few.update(3, "a") == 1


def test_seq_gaps_takes_an_absurd_step_for_a_renumbering_not_billions_lost():
    from schemas.messages import SeqGaps

    g = SeqGaps()
    g.update(10)
    assert g.update(2 ** 64 - 1) == 0 and g.update(2 ** 64) == 0  # forged or corrupt: not loss
    assert g.update(10 + SeqGaps.MAX_STEP) == 0 and g.update(12 + SeqGaps.MAX_STEP) == 1
    assert g.gaps == 1


def test_seq_gaps_on_a_wrapping_numbering_counts_per_sender():
    from schemas.messages import SeqGaps

    s = SeqGaps(modulo=256)
    for q in (250, 251, 252):
        s.update(q, (1, 1))
    assert s.gaps == 0
    s.update(255, (1, 1))  # 253, 254 missing
    s.update(1, (1, 1))  # 0 missing (wrap)
    assert s.gaps == 3
    s.update(7, (1, 100))  # another component starts its own sequence
    assert s.gaps == 3
    s.update(1, (1, 1))  # duplicate: not loss
    assert s.gaps == 3
    s.reset()
    assert s.update(200, (1, 1)) == 0  # a new link: started afresh
