"""The sim judged against real PX4 SITL: bench/report_fidelity.py flies the same mission with the
same stack on both and checks its tolerances (IMU noise, EKF2-like local position, hover thrust,
hold and overshoot, landing outcome). Needs a PX4 SITL (px4_support.install: skipped with the
reason without one, a failure when it is given and does not work)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from harness.processes import ROOT, free_port_base
from tests.support.px4 import install


@pytest.mark.timeout(1500)
def test_fidelity_report_sim_matches_real_px4_within_its_tolerances(tmp_path):
    px4 = install()
    out = tmp_path / "fidelity"
    run = subprocess.run([sys.executable, "bench/report_fidelity.py", "--px4-sitl", str(px4.path), "--output", str(out),
                          "--port-base", str(free_port_base())], cwd=ROOT, capture_output=True, text=True, timeout=1450)
    assert (out / "fidelity.json").exists(), run.stdout[-3000:] + run.stderr[-3000:]
    report = json.loads((out / "fidelity.json").read_text())
    failed = {k: v for k, v in report["checks"].items() if not v}
    assert report["pass"] and not failed, (failed, report["sim"], report["px4"])
    assert run.returncode == 0
    # both flights judged on their own simulator's truth, both landed by themselves
    assert report["px4"]["truth_source"].startswith("PX4 SIH"), report["px4"]["truth_source"]
    assert report["sim"]["truth_source"] == "sim ground truth"
    assert report["sim"]["landed_disarmed"] and report["px4"]["landed_disarmed"]  # every flight of each
    assert len(report["sim"]["per_flight"]) == len(report["px4"]["per_flight"]) == 3
    # the sim is as noisy as SIH (not the 0.05 m/s^2 of the old sim): y accel about 0.85 m/s^2 in the hold
    assert report["sim"]["imu_accel_std_m_s2"][1] > 0.5
    assert Path(report["plot"]).stat().st_size > 20_000
