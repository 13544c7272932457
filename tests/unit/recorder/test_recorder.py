"""The recorder's pure parts: strict-JSON schemas, the MCAP sink's named fields, topics for keys,
and plot refusing what is no recording."""

from __future__ import annotations

from schemas import encode, keys
from services.recorder.mcap_sink import McapSink, read_mcap, topic_for_key
from tests.support.builders import ground_truth as _truth
from tests.support.builders import imu_sample as _imu
from tests.support.recording_check import read_mcap as _read
from tests.support.recording_check import strict_loads, validate_recording


def test_every_schema_is_strict_json_and_messages_with_nan_validate_against_it(tmp_path):
    """NaN (no value) and infinity are written null, and the schema allows null for every number:
    what Foxglove's JSON.parse reads, and what validates. Read back, null is NaN again."""
    from schemas.jsonschema import dumps, json_schema
    from schemas.messages import ALL_MESSAGES, EstimatorHealth, EstimatorState

    for schema in ALL_MESSAGES:
        strict_loads(dumps(json_schema(schema)))  # no NaN or Infinity token anywhere
    sink = McapSink(tmp_path / "r.mcap")
    imu = _imu(1)
    imu.temperature_c = float("nan")
    est = EstimatorState(t_us=5, model="default", roll_rad=0.0, pitch_rad=float("nan"), yaw_rate_rad_s=0.0,
                         z_ned_m=-1.0, vz_ned_m_s=float("inf"), nis={"alt": float("nan")},
                         health=EstimatorHealth(time_since_alt_s=float("inf")))
    assert sink.write("uav/1/sensors/imu", encode(imu), 10)
    assert sink.write("uav/1/estimator/state", encode(est), 11)
    assert sink.write("uav/1/sim/ground_truth", encode(_truth(2)), 12)
    sink.close()
    assert validate_recording(tmp_path / "r.mcap") == {"flightstack.ImuSample": 1, "flightstack.EstimatorState": 1,
                                                        "flightstack.GroundTruth": 1}
    back = read_mcap(tmp_path / "r.mcap")["uav/1/estimator/state"][0]
    assert back.pitch_rad != back.pitch_rad and back.nis["alt"] != back.nis["alt"]  # NaN again


def test_plot_refuses_what_is_no_recording_of_the_vehicle(tmp_path, capsys):
    from services.cli import tools

    assert tools.main("plot", [str(tmp_path / "missing.mcap")]) == 2
    assert "does not exist" in capsys.readouterr().err
    (tmp_path / "text.mcap").write_text("not an mcap file")
    assert tools.main("plot", [str(tmp_path / "text.mcap")]) == 1
    assert "InvalidMagic" in capsys.readouterr().err
    sink = McapSink(tmp_path / "r.mcap")
    sink.write("uav/1/sensors/imu", encode(_imu(1)), 10)
    sink.close()
    assert tools.main("plot", [str(tmp_path / "r.mcap"), "--vehicle", "2"]) == 1
    assert "nothing to plot" in capsys.readouterr().err


def test_topic_for_key_maps_concrete_keys():
    assert topic_for_key("uav/1/sensors/imu") is keys.IMU
    assert topic_for_key("uav/x/health/sim") is keys.SERVICE_STATUS
    assert topic_for_key("uav/x/health/sim/extra") is None
    assert topic_for_key("other/1/sensors/imu") is None


def test_sink_writes_named_fields_with_schemas(tmp_path):
    sink = McapSink(tmp_path / "r.mcap")
    assert sink.write("uav/1/sensors/imu", encode(_imu(1)), 10)
    assert not sink.write("uav/1/sensors/imu", b"garbage", 11)
    assert not sink.write("uav/1/unknown/key", encode(_imu(1)), 12)
    sink.close()
    summary, msgs = _read(tmp_path / "r.mcap")
    assert sink.rejected == {"uav/1/sensors/imu": 1, "uav/1/unknown/key": 1}
    assert msgs == [("uav/1/sensors/imu", "flightstack.ImuSample", msgs[0][2])]
    assert msgs[0][2]["accel_m_s2"] == [0.0, 0.0, -9.81]
    schema = next(iter(summary.schemas.values()))
    assert schema.encoding == "jsonschema"
    assert "accel_m_s2" in schema.data.decode()
