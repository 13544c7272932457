"""What the sequencer knows of its inputs and how fresh it is (services/controller/inputs.py):
old samples dropped, PX4's reboot, the law's dt, the estimate's and the link's problems, holes
ridden through, the controller's own stalls. Directly on :class:`Inputs` first, then through the
sequencer against the scripted PX4."""

from __future__ import annotations

import math

import pytest

from schemas.enums import LandedState
from schemas.messages import EstimatorHealth, LinkStats, LocalPosition, VehicleStatus
from services.controller.actions import SendSetpoint
from services.controller.inputs import Inputs, sample_dt_s
from services.controller.sequencer import Phase
from tests.unit.controller.sequencer_rig import estimate_at, in_flight, make, quick_mission


def _inputs() -> Inputs:
    return Inputs(estimate_timeout_s=0.6, status_timeout_s=3.0, heartbeat_period_s=1.0)


def _lp(t_us: int, **kw) -> LocalPosition:
    return LocalPosition(t_us=t_us, **{"x_ned_m": 1.0, "y_ned_m": 2.0, "z_ned_m": -3.0, "vx_ned_m_s": 0.0,
                                       "vy_ned_m_s": 0.0, "vz_ned_m_s": 0.0, **kw})


def test_dt_is_by_the_sample_times_else_by_the_receive_times_else_zero():
    assert sample_dt_s(1_004_000, 1_000_000, 0.05) == pytest.approx(0.004)
    assert sample_dt_s(1_000_000, 1_000_000, 0.005) == 0.005  # a repeated time: the receive times
    assert sample_dt_s(1_200_000, 1_000_000, 0.004) == 0.004  # 0.2 s by PX4's clock: not a step
    assert sample_dt_s(1_004_000, None, 0.004) == 0.004
    assert sample_dt_s(1_200_000, 1_000_000, 0.2) == 0.0  # a hole either way: no step
    assert sample_dt_s(1_004_000, None, math.inf) == 0.0


def test_estimates_not_newer_are_dropped_and_counted_and_the_first_is_kept():
    i = _inputs()
    first = estimate_at(10_000_000)
    assert not i.drop_if_old(first, reboot_possible=False) and i.take_estimate(first, 1.0) is not None
    for t_us in (10_000_000, 9_996_000):  # repeated, older
        assert i.drop_if_old(estimate_at(t_us), reboot_possible=False)
    assert i.estimates_dropped == 2 and i.est is first
    assert not i.drop_if_old(estimate_at(10_004_000), reboot_possible=False)


def test_a_jump_back_of_more_than_a_second_before_the_stream_is_px4_rebooting():
    i = _inputs()
    i.take_estimate(estimate_at(30_000_000), 1.0)
    assert i.drop_if_old(estimate_at(29_500_000), reboot_possible=True)  # 0.5 s back: an old sample
    assert not i.drop_if_old(estimate_at(2_000_000), reboot_possible=True)  # 28 s back: PX4 restarted
    dt, _ = i.take_estimate(estimate_at(2_000_000), 1.004)
    assert i.est.t_us == 2_000_000 and dt == pytest.approx(0.004)  # the receive times: no clock step in dt
    assert not i.drop_if_old(estimate_at(2_004_000), reboot_possible=False)
    # once streaming a reboot is no fresh start: the jump is dropped (and the estimate goes stale)
    assert i.drop_if_old(estimate_at(1_000_000), reboot_possible=False)


def test_the_estimates_problem_says_what_is_wrong():
    i = _inputs()
    assert i.estimate_problem(0.0) == "no estimate yet from the estimator"
    bad = estimate_at(1_000_000)
    bad.vz_ned_m_s = math.nan
    assert i.take_estimate(bad, 0.0) is None and i.est is None
    assert i.estimate_problem(0.0) == "estimate has non-finite values"
    e = estimate_at(1_004_000)
    e.health = EstimatorHealth(initialised=False, healthy=False, reason="no baro yet")
    i.take_estimate(e, 0.1)
    assert i.estimate_problem(0.1) == "estimator not initialised: no baro yet"
    e = estimate_at(1_008_000)
    e.health = EstimatorHealth(initialised=True, healthy=False)
    i.take_estimate(e, 0.2)
    assert i.estimate_problem(0.2) == "estimator unhealthy"
    i.take_estimate(estimate_at(1_012_000), 0.3)
    assert i.estimate_problem(0.85) == ""
    assert i.estimate_problem(0.95) == "estimate stale: last one 650 ms ago (limit 600 ms)"  # by our clock


def test_the_link_problem_says_what_is_wrong():
    i = _inputs()
    assert i.link_problem(0.0) == "waiting for the bridge's vehicle status"
    i.on_status(VehicleStatus(link_up=False), 1.0)
    assert i.link_problem(1.0) == "the bridge reports the MAVLink link to PX4 down"
    i.on_status(VehicleStatus(link_up=True), 2.0)
    assert i.link_problem(5.0) == ""
    assert i.link_problem(5.5) == "no vehicle status from the bridge for 3.5 s"


def test_a_local_position_needs_z_only_when_px4_flies_on_it():
    i = _inputs()
    no_z = _lp(1_000_000, z_ned_m=math.nan)
    assert i.take_local_position(no_z, 0.0, with_z=False) is not None and i.lp is no_z
    assert i.take_local_position(_lp(1_010_000, z_ned_m=math.nan), 0.01, with_z=True) is None
    assert i.lp is None  # an invalid one leaves no local position to hold on
    assert i.take_local_position(_lp(1_020_000, xy_valid=False), 0.02, with_z=False) is None
    assert i.take_local_position(_lp(1_030_000), 0.03, with_z=True) == pytest.approx(0.03)  # since the last valid
    assert i.take_local_position(_lp(1_030_000), 0.04, with_z=True) is None  # not newer
    assert i.positions_dropped == 1 and i.lp.t_us == 1_030_000


def test_a_hole_ends_with_the_next_estimate_and_the_longest_is_kept():
    i = _inputs()
    i.take_estimate(estimate_at(1_000_000), 1.0)
    assert i.begin_hole() and not i.begin_hole()  # one hole, counted once
    _, hole_s = i.take_estimate(estimate_at(1_300_000), 1.3)
    assert hole_s == pytest.approx(0.3) and i.hole_since is None
    assert i.begin_hole()
    _, hole_s = i.take_estimate(estimate_at(1_400_000), 1.4)
    assert hole_s == pytest.approx(0.1)
    assert i.ride_throughs == 2 and i.longest_hole_s == pytest.approx(0.3)


def test_after_our_own_stall_the_inputs_ages_count_from_before_it():
    i = _inputs()
    i.take_estimate(estimate_at(1_000_000), 1.0)
    i.on_status(VehicleStatus(link_up=True), 1.0)
    i.begin_hole()
    assert not i.resumed_after_stall(0.0) and not i.resumed_after_stall(math.nan)
    assert i.resumed_after_stall(2.0)
    assert i.estimate_problem(3.1) == "" and i.link_problem(3.1) == ""  # 0.1 s old, not 2.1 s
    _, hole_s = i.take_estimate(estimate_at(1_100_000), 3.1)
    assert hole_s == pytest.approx(0.1)  # the stall is not in the hole
    assert i.own_stalls == 1 and i.longest_own_stall_s == 2.0


def test_the_altimeter_reset_time_is_when_the_estimators_count_changed():
    i = _inputs()
    e = estimate_at(1_000_000)
    e.health.alt_resets = 3  # already reset before we came: no news
    i.take_estimate(e, 1.0)
    assert i.alt_reset_t == -math.inf
    e = estimate_at(1_004_000)
    e.health.alt_resets = 4
    i.take_estimate(e, 1.5)
    assert i.alt_reset_t == 1.5


def test_px4s_heartbeat_time_and_landed_while_armed_come_from_the_status():
    i = _inputs()
    i.on_status(VehicleStatus(link_up=True, link=LinkStats(last_heartbeat_age_s=0.3)), 10.0)
    assert i.hb_t == pytest.approx(9.7)
    i.on_status(VehicleStatus(link_up=True, link=LinkStats(last_heartbeat_age_s=math.inf)), 10.2)
    assert i.hb_t == pytest.approx(9.7)  # no age reported: the last one stands
    on_ground = VehicleStatus(link_up=True, armed=True, landed_state=LandedState.ON_GROUND)
    i.on_status(on_ground, 11.0)
    i.on_status(on_ground, 12.0)
    assert not i.landed_while_armed()  # a heartbeat period: the armed bit may lag the landed state
    i.on_status(on_ground, 12.3)
    assert i.landed_while_armed()
    i.on_status(VehicleStatus(link_up=True, armed=True, landed_state=LandedState.IN_AIR), 12.5)
    assert not i.landed_while_armed()


def test_texts_about_a_refusal_are_the_recent_ones_and_for_arming_the_last_preflight_failure():
    i = _inputs()
    i.on_text("Preflight Fail: heading estimate not stable", 1.0)
    i.on_text("Preflight Fail: baro missing", 2.0)
    i.on_text("Takeoff detected", 5.0)
    i.on_text("Arming denied: Resolve system health failures first", 10.1)
    assert i.texts_about("set_mode", 10.0) == ["Arming denied: Resolve system health failures first"]
    assert i.texts_about("arm", 10.0) == ["Preflight Fail: baro missing",
                                          "Arming denied: Resolve system health failures first"]


def test_px4_rebooting_before_the_stream_starts_the_estimates_afresh():
    # the controller waits for the estimate while PX4 reboots: its boot clock starts again near 0,
    # and the estimates from then on are taken (not dropped as old); the flight goes on from them
    px4 = make()
    px4.estimate_healthy = False
    px4.run(2.0, until=lambda p: False)
    assert px4.seq.phase is Phase.WAIT_ESTIMATE
    px4.uptime0 -= 25.0  # PX4 rebooted: its clock is 25 s behind where it was
    px4.estimate_healthy = True
    px4.run(80.0)
    assert px4.seq.success, px4.reasons()
    assert px4.seq.estimates_dropped == 0


@pytest.mark.parametrize("px4_clock", ["paused", "running"])
def test_a_half_second_hole_in_the_estimates_does_not_end_the_flight(px4_clock):
    # PX4 SITL's stream has holes of 100-230 ms (PX4's own clock paused meanwhile); 0.5 s is well
    # within the estimate timeout (and PX4's COM_OF_LOSS_T of 1 s): the mission goes on
    px4 = make(mission=quick_mission(hold_s=4.0))
    in_flight(px4)
    px4.estimator_alive = False
    px4.run(0.5, until=lambda p: False)
    if px4_clock == "paused":
        px4.clock_paused_s += 0.5
    px4.estimator_alive = True
    px4.run(80.0)
    assert px4.seq.success, px4.reasons()
    assert Phase.FAILSAFE not in px4.phase_path()
    assert "land" not in [c[1] for c in px4.commands]
    assert not any("estimate stale" in r for r in px4.reasons())


def test_estimates_not_newer_than_the_last_one_are_dropped_and_counted():
    px4 = make(mission=quick_mission(hold_s=30.0))
    in_flight(px4)
    seq = px4.seq
    last = seq.est
    for t_us in (last.t_us - 4000, last.t_us):  # older, and a repeat of the same sample time
        actions = seq.on_estimate(estimate_at(t_us, z=-10.0), px4.t)
        assert not [a for a in actions if isinstance(a, SendSetpoint)]  # no setpoint from an old sample
        assert seq.est is last
    assert seq.estimates_dropped == 2
    assert seq.on_estimate(estimate_at(last.t_us + 4000), px4.t + 0.004)  # a newer one is used again
    assert seq.est.t_us == last.t_us + 4000 and seq.estimates_dropped == 2


def test_old_estimates_do_not_keep_the_estimate_fresh():
    # the estimator replays one old sample over and over: that is a stale estimate (failsafe)
    px4 = make(mission=quick_mission(hold_s=30.0))
    in_flight(px4)
    old = px4.seq.est
    px4.estimator_alive = False
    px4.hooks.append((lambda p: p._take(p.seq.on_estimate(old, p.t)) and False, lambda p: None))
    px4.run(1.0, until=lambda p: p.seq.phase is Phase.FAILSAFE)
    assert px4.seq.phase is Phase.FAILSAFE
    assert px4.seq.reason.startswith("estimate stale")
    assert px4.seq.estimates_dropped > 10


def test_a_hole_is_ridden_through_level_at_hover_thrust_and_the_mission_resumes():
    px4 = make(mission=quick_mission(hold_s=6.0))
    px4.run(60.0, until=lambda p: p.seq.runner.index == 1 and p.t - p.seq.runner.step_t > 2.0)
    t_hole, z0 = px4.t, px4.z
    px4.estimator_alive = False
    px4.run(0.5, until=lambda p: False)
    px4.estimator_alive = True
    hole = [(t, sp) for t, sp in px4.setpoints if t_hole + 0.07 <= t <= t_hole + 0.5]
    assert len(hole) >= 20  # fresh setpoints at 50 Hz throughout
    assert all(abs(sp.q_wxyz[1]) < 1e-9 and abs(sp.q_wxyz[2]) < 1e-9 for _, sp in hole)
    assert abs(px4.z - z0) < 0.05  # the hover thrust held it
    px4.run(80.0)
    assert px4.seq.success and px4.seq.ride_throughs == 1, px4.reasons()
    assert 0.45 <= px4.seq.longest_hole_s <= 0.55
    assert any("estimates back after a" in r for r in px4.reasons())


def test_the_controllers_own_stall_is_not_taken_for_an_estimate_hole():
    px4 = make(mission=quick_mission(hold_s=6.0))
    in_flight(px4)
    seq = px4.seq
    # the process was stopped 0.8 s: nothing came in, nothing went out; then it runs again
    px4.t += 0.8
    px4._take(seq.resumed_after_stall(px4.t, 0.8))
    px4._take(seq.tick(px4.t))
    assert seq.phase is Phase.MISSION and seq.own_stalls == 1 and seq.ride_throughs == 0
    px4.run(80.0)
    assert seq.success, px4.reasons()
    # without the shell's word the same silence is an estimate gone stale
    px4 = make(mission=quick_mission(hold_s=6.0))
    in_flight(px4)
    px4.t += 0.8
    px4._take(px4.seq.tick(px4.t))
    assert px4.seq.phase is Phase.FAILSAFE and "estimate stale" in px4.seq.reason
