"""The soak's counters in three minutes: ``bench/bench_soak.py`` as a user runs it (the whole stack on
the sim at 1 kHz IMU, one long hover), its JSON judged: no record lost between the first and the
last of any key, none sent before the first or after the last recorded (each publisher's own count,
logged as it stops), memory flat, the loop's p99 measured at the start and the end of the hover.
The 30-minute run's result is the bench's reference (bench/results/soak.json, quoted in the README).
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from harness.processes import ROOT, free_port_base


@pytest.mark.timeout(420)
def test_three_minutes_at_1khz_lose_nothing_at_either_end_and_do_not_grow(tmp_path):
    r = subprocess.run([sys.executable, "bench/bench_soak.py", "--duration-s", "180", "--warmup-s", "30",
                        "--window-s", "45", "--output", str(tmp_path / "soak"), "--port-base", str(free_port_base())],
                       cwd=ROOT, capture_output=True, text=True, timeout=400)
    assert r.stdout.strip(), f"no result from the soak:\n{r.stderr[-3000:]}"
    result = json.loads(r.stdout)
    said = json.dumps(result, indent=1)
    assert result["exit_code"] == 0 and result["mission_success"] and result["landed_disarmed"], said
    # 1 kHz asked, on the vehicle's clock (per host second it is lower when the host stalls the sim)
    assert 950 <= result["imu_hz_vehicle_clock"] <= 1010, said
    assert result["lost_records"]["total"] == 0, said
    # every service's keys counted (the publishers' last words reached stack.log), none short
    assert result["unrecorded_at_ends"]["keys_counted"] >= 15 and result["unrecorded_at_ends"]["total"] == 0, said
    growth = result["rss_growth_mb"]
    assert set(growth) == {"recorder", "px4_bridge", "sim", "estimator", "controller"}, said
    assert max(growth.values()) <= result["goal"]["rss_growth_mb_max"], said
    p99 = result["loop_p99_us"]
    assert p99["start"] > 0 and p99["end"] > 0, said
    assert result["met"] and r.returncode == 0, said
    print(f"\nsoak 180 s: {result['records']} records, lost 0, RSS growth max {max(growth.values()):.2f} MB, "
          f"loop p99 {p99['start']:.0f} -> {p99['end']:.0f} us")
