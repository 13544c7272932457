"""The recorder writes every key to MCAP with JSON Schemas and loses nothing on SIGTERM."""

from __future__ import annotations

import json
import time

import pytest
from mcap.reader import make_reader
from recording_check import strict_loads, validate_recording

from harness.processes import ServiceProcess, client, free_port_base, stack_env, wait_until
from schemas import encode, keys
from schemas.messages import GroundTruth, ImuSample
from services.recorder.mcap_sink import McapSink, read_mcap, topic_for_key


def _imu(i: int) -> ImuSample:
    return ImuSample(t_us=i, accel_m_s2=(0.0, 0.0, -9.81), gyro_rad_s=(0.0, 0.0, 0.001 * i),
                     accel_dt_s=0.001, gyro_dt_s=0.001)


def _truth(i: int) -> GroundTruth:
    return GroundTruth(t_us=i, position_ned_m=(0.0, 0.0, -1.0 * i), velocity_ned_m_s=(0.0, 0.0, 0.0),
                       q_wxyz=(1.0, 0.0, 0.0, 0.0), roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0,
                       angular_velocity_frd_rad_s=(0.0, 0.0, 0.0), specific_force_frd_m_s2=(0.0, 0.0, -9.81),
                       motor_thrust_n=(2.45, 2.45, 2.45, 2.45), on_ground=False)


def _read(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        msgs = [(ch.topic, sch.name, json.loads(m.data)) for sch, ch, m in reader.iter_messages()]
    return summary, msgs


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


@pytest.mark.integration
def test_a_fast_key_is_read_back_decimated_and_counted_whole(tmp_path):
    sink = McapSink(tmp_path / "r.mcap")
    for i in range(100):  # 1 kHz for 0.1 s, receive times in µs
        assert sink.write("uav/1/sensors/imu", encode(_imu(i)), 1_000_000 + 1000 * i)
        if i % 10 == 0:
            assert sink.write("uav/1/sim/ground_truth", encode(_truth(i)), 1_000_000 + 1000 * i)
    sink.close()
    counts: dict[str, int] = {}
    rec = read_mcap(tmp_path / "r.mcap", counts=counts, max_rate_hz={"uav/1/sensors/imu": 100.0})
    assert [m.t_us for m in rec["uav/1/sensors/imu"]] == list(range(0, 100, 10))  # every 10 ms
    assert len(rec["uav/1/sim/ground_truth"]) == 10  # other keys whole
    assert counts == {"uav/1/sensors/imu": 100, "uav/1/sim/ground_truth": 10}


def test_recorder_process_keeps_every_message_through_sigterm(tmp_path):
    base = free_port_base()
    out = tmp_path / "flight.mcap"
    rec = ServiceProcess.module("services.recorder", "--output", str(out), env=stack_env(base))
    n = 2000
    with client(base) as c:
        wait_until(lambda: "recorder" in c.alive_services(), 15, "the recorder")
        time.sleep(0.5)  # let its subscription propagate
        imu = c.publisher(keys.IMU)
        truth = c.publisher(keys.GROUND_TRUTH)
        t0 = time.monotonic()
        for i in range(n):  # about 1 kHz of IMU plus ground truth
            imu.put(_imu(i))
            if i % 10 == 0:
                truth.put(_truth(i))
            while time.monotonic() < t0 + (i + 1) / 1000:
                pass
        # SIGTERM right after the burst: the recorder must drain and close the file.
        time.sleep(0.2)
        assert rec.stop() == 0
    _, msgs = _read(out)
    imu_msgs = [m for topic, _, m in msgs if topic == "uav/1/sensors/imu"]
    truth_msgs = [m for topic, _, m in msgs if topic == "uav/1/sim/ground_truth"]
    assert [m["t_us"] for m in imu_msgs] == list(range(n))
    assert len(truth_msgs) == n // 10
    assert "recording closed" in rec.output()
