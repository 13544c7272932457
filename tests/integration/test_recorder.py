"""The recorder as a process: a fast key decimated on read-back and counted whole, and every message
kept through SIGTERM."""

from __future__ import annotations

import time

from harness.processes import ServiceProcess, client, free_port_base, stack_env, wait_until
from schemas import encode, keys
from services.recorder.mcap_sink import McapSink, read_mcap
from tests.support.builders import ground_truth as _truth
from tests.support.builders import imu_sample as _imu
from tests.support.recording_check import read_mcap as _read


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
