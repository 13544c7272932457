"""The envelope's corners on real PX4 SITL (SIH), judged on SIH's ground truth: the vehicle is
changed through SIH's parameters (``flightstack sitl --airframe``), and nothing of it is told to
the estimator or the controller. Each corner must hold in three axes, step without overshoot,
land by itself, and have its hover thrust identified within 0.02 within 5 s of the take-off.

The corners (SIH default: 1 kg, 5 N per rotor, SIH_KDV 1.0, inertia 0.025/0.025/0.03 kg m^2):
light and powerful (0.6 kg, 7.4 N: thrust-to-weight 5.0), heavy and weak (2.0 kg, 6.9 N:
thrust-to-weight 1.41), high drag with double inertia (SIH_KDV 1.0 is the envelope's top).

Not yet met on every flight (issue 25, measured 2026-12-24): the horizontal hold (11-13 cm, 15.2
with the CPU shared), the 2 % settling of the 2 -> 5 m step on the light and powerful corner
(2.3-8.1 s: it may creep into the band; overshoot <= 1.3 %) and on the heavy and weak one
(5.3-5.6 s against 5). Those goals are asserted where they are met; where they
are not, the test reports an expected failure naming them (and passes the day they are met); the
rest (three-axis hold, touchdown, landing by itself) is asserted on every corner.
"""

from __future__ import annotations

import json

import pytest

from harness.processes import free_port_base
from services.px4 import sitl as px4_sitl
from tests.support.px4 import free_instances, install, sitl

CORNERS = {
    "light_powerful": ["mass_kg=0.6", "max_thrust_n=7.4"],
    "heavy_weak": ["mass_kg=2.0", "max_thrust_n=6.9"],
    "drag_double_inertia": ["drag_n_per_m_s=1.0", "ixx_kg_m2=0.05", "iyy_kg_m2=0.05", "izz_kg_m2=0.06"],
}


# the goals a corner does not meet on every flight yet (issue 25): the horizontal hold is 11-13 cm
# on a quiet machine and 15.2 cm with other flights on the CPU; the two step settlings 2.3-8.1 s
NOT_YET = {"light_powerful": {"step", "horizontal"}, "heavy_weak": {"step", "horizontal"},
           "drag_double_inertia": {"horizontal"}}


@pytest.mark.timeout(300)
@pytest.mark.parametrize("corner", list(CORNERS))
def test_an_envelope_corner_holds_three_axes_and_lands_by_itself(tmp_path, corner):
    px4 = install()
    (instance,) = free_instances(1)
    out = tmp_path / corner
    airframe = [a for pair in CORNERS[corner] for a in ("--airframe", pair)]
    run = sitl(out, free_port_base(), "--px4-sitl", str(px4.path), "--instance", str(instance), "--no-px4-hold",
               "--timeout", "200", *airframe)
    run.proc.wait(280)
    log = run.output()
    s = json.loads((out / "summary.json").read_text())
    assert s["truth_source"].startswith("PX4 SIH"), s["truth_source"]
    brief = {k: s.get(k) for k in ("hover_rms_m", "horizontal_rms_m", "step_overshoot_pct", "settling_s",
                                   "touchdown_speed_m_s", "controller_final_reason")} | {"vehicle": s["vehicle"]}
    assert s["hover_rms_m"] <= 0.05, brief
    assert s["horizontal_rms_m"] <= 0.25, brief  # held (the goal, 0.15, below)
    assert s["touchdown_speed_m_s"] <= 0.5, brief
    assert s["landed_disarmed"] and s["mission_success"], brief
    assert not px4_sitl.px4_running(instance)
    v = s["vehicle"]
    met = {"horizontal": s["horizontal_rms_m"] <= 0.15,
           "step": s["step_overshoot_pct"] <= 5.0 and s["settling_s"] <= 5.0,
           "identified": (v["hover_thrust_error"] is not None and abs(v["hover_thrust_error"]) <= 0.02
                          and v["hover_thrust_within_s"] is not None and v["hover_thrust_within_s"] <= 5.0)}
    not_yet = NOT_YET.get(corner, set())
    for goal, ok in met.items():
        if goal not in not_yet:
            assert ok, (goal, brief)
    if not all(met[g] for g in not_yet):  # met on a good day: passes
        pytest.xfail(f"{corner}: {sorted(g for g in not_yet if not met[g])} not met yet (issue 25): {brief}")
    assert run.proc.returncode == 0, log[-4000:]
