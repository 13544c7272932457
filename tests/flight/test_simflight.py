"""The sequencer and control law closed around the sim's emulated PX4 (BatchSim), in sim time.

No processes: the same pure core the service runs, driving ``services.sim.batch.BatchSim`` with
the estimate from the estimator's EKF core (``harness.simflight``). PX4's rules are
the sim's (offboard signal, refusals, failsafes, land detection, auto-disarm). Quality numbers
are the report's job (bench/report_controller.py, by the same analysis as every recorded flight);
these tests check behaviour.
"""

from __future__ import annotations

import pytest

from harness.simflight import BatchFlight, wait_boot
from services.cli.sitl.analysis import analyse
from services.controller.mission import mission_from_dict
from services.controller.sequencer import Phase
from services.controller.sequencer_config import SequencerConfig


def mission(hold_s: float = 3.0, alt: float = 2.0):
    return mission_from_dict({"name": "t", "steps": [{"takeoff": alt}, {"hold": hold_s}, {"land": True}]})


def ready_flight(m, **kw) -> BatchFlight:
    f = BatchFlight(m, seed=kw.pop("seed", 2), **kw)
    wait_boot(f, 6.0)  # PX4 past its "heading estimate not stable" window
    return f


def _px4_lands(f: BatchFlight) -> bool:
    """The FAILSAFE saw PX4 take LAND (it commands nothing more; it may watch PX4 land until it disarms)."""
    return "PX4 accepted LAND and lands by itself (mode AUTO_LAND)" in f.seq.reason


def test_flies_takeoff_hover_land_and_px4_agrees():
    f = ready_flight(mission())
    assert f.fly(timeout_s=120.0)
    assert f.seq.success, f.seq.timeline
    assert f.seq.phase is Phase.DONE
    ap = f.sim.autopilot
    assert not ap.armed  # disarmed on the ground
    peak = max(f.log.truth[0].z - s.z for s in f.log.truth)
    assert 1.9 < peak < 2.2
    assert f.log.truth[-1].on_ground
    texts = [t for _, t in f.log.texts]
    assert "Armed by external command" in texts and "Takeoff detected" in texts
    assert "Failsafe activated" not in texts
    # landed the way PX4 accepts: one disarm, taken at once, after PX4's own land detection
    assert "Disarming denied: not landed" not in texts
    assert [c[1] for c in f.log.commands].count("disarm") == 1
    # PX4 was in OFFBOARD the whole flight (no failsafe mode in between)
    flying = [s.nav for s in f.log.truth if s.armed]
    assert set(flying) == {"OFFBOARD"}


def test_the_batch_flight_is_judged_by_the_same_analysis_as_a_recorded_one():
    """The batch flight records what flightstack sitl would (truth, statuses, setpoints, estimates,
    on the sim clock), and services.cli.sitl.analysis judges it: the sitl mission (take off to 2 m,
    step to 5 m, hold, land) meets every goal, its one step found from the statuses."""
    m = mission_from_dict({"name": "sitl", "steps": [{"takeoff": 2.0}, {"hold": 4.0}, {"altitude": 5.0},
                                                     {"hold": 22.0}, {"land": True}]})
    f = ready_flight(m)
    assert f.fly(timeout_s=200.0)
    s = analyse(f.record)
    assert [(st["from_m"], st["to_m"]) for st in s["steps"]] == [pytest.approx((2.0, 5.0))]
    assert s["hover_altitude_m"] == pytest.approx(5.0) and s["hover_window_s"] == 20.0
    assert s["passed"], s["checks"]
    assert s["estimator_rmse"]["z_m"] < 0.1  # the EKF core's estimates are judged too


def test_cold_start_waits_for_px4s_prearm_report_and_arms_first_time():
    # the sim reports SYS_STATUS' pre-arm bit (VehicleStatus.prearm_ok): the stream starts once it
    # turns True (PX4's estimator ready at boot_arming_delay_s), not on the uptime guess
    f = BatchFlight(mission(), seed=3)  # controller starts with PX4's boot
    ready_t = f.sim.autopilot.p.boot_arming_delay_s
    assert f.fly(timeout_s=120.0)
    assert f.seq.success
    assert [c[1] for c in f.log.commands].count("arm") == 1
    assert not any(c[3] != 0 for c in f.log.commands)  # nothing refused
    # on the first status that shows it (5 Hz): no heartbeat alignment by default (heartbeat_lead_s 0)
    assert ready_t <= f.log.first_setpoint_t < ready_t + 0.25
    reasons = [r for _, _, r in f.seq.timeline]
    assert "waiting for PX4's pre-arm checks to pass (SYS_STATUS: not ready to arm)" in reasons
    assert not any("finish booting" in r for r in reasons)


def test_cold_start_without_prearm_report_waits_for_the_uptime_guess():
    # an autopilot that does not report its pre-arm checks: the uptime guess (min_px4_uptime_s)
    f = BatchFlight(mission(), seed=3, report_prearm=False)
    assert f.fly(timeout_s=120.0)
    assert f.seq.success
    assert [c[1] for c in f.log.commands].count("arm") == 1
    assert f.log.first_setpoint_t >= 5.5
    assert any("waiting for PX4 to finish booting" in r for _, _, r in f.seq.timeline)


def test_cold_start_arming_refused_then_retried_with_px4s_reason():
    # no pre-arm report and no uptime wait: PX4 refuses arming its first 5 s; the controller retries
    f = BatchFlight(mission(), SequencerConfig(min_px4_uptime_s=0.0), seed=3, report_prearm=False)
    assert f.fly(timeout_s=120.0)
    assert f.seq.success
    reasons = [r for _, _, r in f.seq.timeline]
    assert "PX4 refused arming: Preflight Fail: heading estimate not stable; retry 1/8 in 0.5 s" in reasons
    assert any("retry 2/8 in 1 s" in r for r in reasons)
    assert f.log.first_setpoint_t < 1.0


def test_the_sequencers_clock_never_goes_back():
    # batches of 20 physics steps hold 5 IMU samples (each at its own time) and the status, local
    # position, ... of the batch: `now` follows the message times and never steps back
    f = ready_flight(mission())
    f.clock_log = []
    end = f.t + 120.0
    while not f.seq.done and f.t < end:
        f.step(20)
    assert f.seq.success
    assert len(f.clock_log) > 2000
    back = [(a, b) for a, b in zip(f.clock_log, f.clock_log[1:], strict=False) if b < a]
    assert back == []


def test_stop_in_flight_px4_lands_by_itself():
    f = ready_flight(mission(hold_s=60.0))
    assert f.run_until(lambda fl: fl.seq.phase is Phase.MISSION and fl.truth_height() > 1.5, 60.0)
    f._take(f.seq.stop(f.t, "SIGTERM"))
    assert f.seq.phase is Phase.FAILSAFE and not f.seq.done
    assert f.run_until(_px4_lands, 5.0)
    assert f.seq.reason.startswith("controller stopping (SIGTERM) while armed; PX4 accepted LAND and lands by itself "
                                   "(mode AUTO_LAND)")
    assert f.sim.nav_state_name == "AUTO_LAND"
    assert f.run_until(lambda fl: not fl.sim.armed, 60.0)
    assert f.log.truth[-1].on_ground
    assert f.seq.done or f.run_until(lambda fl: fl.seq.done, 70.0)  # (it may watch PX4 land until it disarms)
    assert f.seq.phase is Phase.FAILSAFE and not f.seq.success
    assert [c[1] for c in f.log.commands] == ["set_mode", "arm", "land"]


def test_estimator_dies_in_flight_px4_lands_by_itself():
    f = ready_flight(mission(hold_s=60.0))
    assert f.run_until(lambda fl: fl.seq.phase is Phase.MISSION and fl.truth_height() > 1.5, 60.0)
    f.estimates_on = False
    assert f.run_until(_px4_lands, 5.0)
    assert f.seq.phase is Phase.FAILSAFE
    assert f.seq.reason.startswith("estimate stale")
    assert f.sim.nav_state_name == "AUTO_LAND"
    n_sp = len(f.log.setpoints)
    # PX4 lands and disarms by itself; the controller sends nothing more
    assert f.run_until(lambda fl: not fl.sim.armed, 60.0)
    assert f.log.truth[-1].on_ground
    assert f.seq.done or f.run_until(lambda fl: fl.seq.done, 70.0)  # (it may watch PX4 land until it disarms)
    assert len(f.log.setpoints) == n_sp
    assert [c[1] for c in f.log.commands] == ["set_mode", "arm", "land"]


def test_pilot_switches_to_hold_controller_stops_and_stays_out():
    f = ready_flight(mission(hold_s=60.0))
    assert f.run_until(lambda fl: fl.seq.phase is Phase.MISSION and fl.truth_height() > 1.5, 60.0)
    assert f.sim.command("set_mode", mode="HOLD")[0] == 0  # the pilot, on PX4 directly
    assert f.run_until(lambda fl: fl.seq.done, 5.0)
    assert f.seq.phase is Phase.ABORTED
    assert f.seq.reason.startswith("vehicle left OFFBOARD by itself: now AUTO_LOITER")
    n_sp, n_cmd = len(f.log.setpoints), len(f.log.commands)
    f.run_for(5.0)
    assert len(f.log.setpoints) == n_sp and len(f.log.commands) == n_cmd
    assert f.sim.nav_state_name == "AUTO_LOITER" and f.sim.armed  # PX4 holds; nobody re-entered OFFBOARD
    assert f.truth_height() > 1.0


def test_offboard_loss_failsafe_of_px4_is_reported():
    """If the setpoints stop reaching PX4 (the bridge drops them), PX4's own failsafe takes over:
    the controller sees the vehicle leave OFFBOARD and reports it as PX4's failsafe."""
    f = ready_flight(mission(hold_s=60.0), sequencer=SequencerConfig())
    assert f.run_until(lambda fl: fl.seq.phase is Phase.MISSION and fl.truth_height() > 1.5, 60.0)
    f.setpoint_delay_steps = 10**9  # nothing reaches PX4 any more
    assert f.run_until(lambda fl: fl.seq.done, 10.0)
    assert f.seq.phase is Phase.ABORTED
    assert "vehicle left OFFBOARD by itself" in f.seq.reason and "PX4 failsafe" in f.seq.reason
    assert "Failsafe activated" in [t for _, t in f.log.texts]


def test_local_position_as_estimate_fallback_flies_too():
    f = ready_flight(mission(), estimate_source="local_position")
    assert "LocalPosition" in f.estimate_source
    assert f.fly(timeout_s=120.0)
    assert f.seq.success


def test_position_hold_keeps_the_vehicle_over_its_start_point_in_wind():
    m = mission_from_dict({"name": "t", "position_hold": True,
                           "steps": [{"takeoff": 3.0}, {"hold": 15.0}, {"land": True}]})
    m_free = mission_from_dict({"name": "t", "steps": [{"takeoff": 3.0}, {"hold": 15.0}, {"land": True}]})
    drift = {}
    for name, mm in (("hold", m), ("free", m_free)):
        f = ready_flight(mm, sim_kwargs={"wind": (2.0, 0.0, 0.0)})
        assert f.fly(timeout_s=120.0)
        assert f.seq.success
        t0 = f.log.truth[0]
        drift[name] = max(((s.x - t0.x) ** 2 + (s.y - t0.y) ** 2) ** 0.5 for s in f.log.truth)
    # held on PX4's local position, which wanders like EKF2's on SIH (0.5-0.8 m worst horizontally)
    assert drift["hold"] < 1.6
    assert drift["free"] > 3 * drift["hold"]
