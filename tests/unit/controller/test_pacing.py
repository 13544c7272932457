"""When the controller sends (services/controller/pacing.py): the idle setpoints' fixed grid, the
flight setpoints' grid on IMU time at ``max_setpoint_hz``, the status on change and at 10 Hz.
Directly on the grids first, then through the sequencer against the scripted PX4."""

from __future__ import annotations

import itertools
import random

from schemas.messages import EstimatorHealth, EstimatorState, VehicleStatus
from services.controller.actions import SendSetpoint
from services.controller.pacing import IdleGrid, ImuGrid, StatusPacer
from services.controller.sequencer import Phase, Sequencer
from services.controller.sequencer_config import SequencerConfig
from tests.unit.controller.sequencer_rig import make, quick_mission


def test_idle_grid_keeps_its_slots_whatever_the_events_jitter():
    grid = IdleGrid(0.02)
    assert grid.due(1.000)
    assert not grid.due(1.010)  # the slot at 1.02 has not come
    assert grid.due(1.0235)  # late: it takes the 1.02 slot; the next is 1.04, not 1.0435
    assert not grid.due(1.039)
    assert grid.due(1.04)
    assert grid.due(1.06 - 1e-6)  # a float's sum a hair early is on time


def test_idle_grid_restarts_after_a_gap_instead_of_catching_up():
    grid = IdleGrid(0.02)
    assert grid.due(0.0)
    assert grid.due(0.5)  # 24 slots missed: one setpoint now, not a burst
    assert not grid.due(0.51)
    assert grid.due(0.52)


def test_imu_grid_answers_every_estimate_of_an_imu_at_the_limit_jitter_and_all():
    grid = ImuGrid(250.0)
    t_us = [0, 4000, 8900, 12000, 15100, 20000, 24000]  # 4 ms apart, up to 0.9 ms off
    assert all(grid.take(t) for t in t_us)
    assert grid.not_answered == 0


def test_imu_grid_answers_every_nth_estimate_of_a_faster_imu_and_counts_the_others():
    grid = ImuGrid(250.0)
    answered = [t for t in range(0, 40_000, 1000) if grid.take(t)]  # 1 kHz
    # the first slot after the first estimate is taken half a period early; then every 4th
    assert answered == [0, *range(2000, 40_000, 4000)]
    assert grid.not_answered == 40 - len(answered)


def test_imu_grid_restarts_after_a_hole_and_after_the_clock_went_back():
    grid = ImuGrid(250.0)
    assert grid.take(0) and grid.take(4000)
    assert grid.take(104_000)  # a 100 ms hole: answered, the grid starts again from it
    assert not grid.take(105_000) and grid.take(108_000)
    assert grid.take(50_000)  # PX4's clock went back (more than two periods): answered, grid from here
    assert not grid.take(51_000) and grid.take(54_000)


def test_status_pacer_publishes_on_change_and_at_its_period():
    pacer = StatusPacer(0.1)
    assert pacer.due(0.0, ("STREAM", "a"))
    assert not pacer.due(0.05, ("STREAM", "a"))  # nothing new
    assert pacer.due(0.06, ("STREAM", "b"))  # changed
    assert not pacer.due(0.15, ("STREAM", "b"))
    assert pacer.due(0.16, ("STREAM", "b"))  # 0.1 s since the last one
    assert pacer.due(0.17, ("STREAM", "b"), force=True)


def test_flight_setpoints_carry_the_px4_time_of_the_estimate_they_answer():
    px4 = make()
    px4.run(80.0)
    assert px4.seq.success
    est_t_us = dict(px4.estimate_t_us)  # our time -> the t_us of the estimate given then
    t_mission = px4.phase_entries(Phase.MISSION)[0]
    t_cut = px4.phase_entries(Phase.DISARM)[0]
    sent = list(zip(px4.setpoints, px4.setpoint_phases, strict=True))
    flight = [(t, sp) for (t, sp), _ in sent if t_mission < t < t_cut]
    assert len(flight) > 1000
    assert all(sp.sample_t_us == est_t_us[t] > 0 for t, sp in flight)
    # at a 250 Hz IMU every estimate of the flight is answered (max_setpoint_hz)
    assert len(flight) == sum(1 for t, _ in px4.estimate_t_us if t_mission < t < t_cut)
    idle = [sp for (t, sp), ph in sent if ph in (Phase.STREAM, Phase.REQUEST_OFFBOARD) or t > t_cut]
    assert len(idle) > 20 and all(sp.sample_t_us == 0 for sp in idle)


def test_a_1khz_imu_is_answered_at_max_setpoint_hz_each_setpoint_carrying_its_estimates_trace():
    """The control law runs on every estimate; setpoints go out at most at max_setpoint_hz (PX4
    flies attitude setpoints at its IMU integration rate), each with the trace of the estimate it
    answers (its IMU sample's receive and publish times, the estimate's publish time)."""
    px4 = make(max_setpoint_hz=250.0)
    plain = px4.estimate

    def traced() -> EstimatorState:
        e = plain()
        e.imu_rx_us, e.imu_pub_us, e.pub_us = e.t_us + 7, e.t_us + 9, e.t_us + 11
        return e

    px4.estimate = traced
    px4.run(40.0, dt=0.001)
    assert px4.seq.success
    t_mission, t_cut = px4.phase_entries(Phase.MISSION)[0], px4.phase_entries(Phase.DISARM)[0]
    flight = [sp for (t, sp), _ in zip(px4.setpoints, px4.setpoint_phases, strict=True) if t_mission < t < t_cut]
    gaps = [b.sample_t_us - a.sample_t_us for a, b in itertools.pairwise(flight)]
    # every 4th estimate of 1 kHz: 250 Hz (the grid's first slot may be taken half a period early)
    assert len(flight) > 500 and gaps.count(4000) >= len(gaps) - 1 and min(gaps) >= 2000
    assert all((sp.sample_rx_us, sp.sample_pub_us, sp.estimate_pub_us) ==
               (sp.sample_t_us + 7, sp.sample_t_us + 9, sp.sample_t_us + 11) for sp in flight)
    assert px4.seq.estimates_not_answered >= 2.9 * len(flight)  # the law ran on them; no setpoint


def test_status_published_on_change_and_at_10_hz():
    px4 = make()
    px4.run(5.0, until=lambda p: False)
    times = [t for t, _ in px4.statuses]
    assert len(times) >= 45
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert max(gaps) <= 0.1 + 0.021
    # every phase of those 5 s is published, in order (the script arms at 3 s); WAIT_ESTIMATE lasts
    # no time here (the estimate is there when the link comes up), so it is in the timeline only
    phases = [p for p, _ in itertools.groupby(st.phase for _, st in px4.statuses)]
    assert phases == ["WAIT_LINK", "STREAM", "REQUEST_OFFBOARD", "ARM", "MISSION"]
    assert px4.phase_path() == [Phase.WAIT_LINK, Phase.WAIT_ESTIMATE, Phase.STREAM, Phase.REQUEST_OFFBOARD,
                                Phase.ARM, Phase.MISSION]


def test_idle_setpoints_keep_50_hz_when_the_events_are_jittered():
    # events (estimates) every 1..9 ms at random: the idle stream stays on its 20 ms grid, so 20 s
    # of streaming give 1000 setpoints, not one per "first event at least 20 ms after the last"
    rng = random.Random(7)
    seq = Sequencer(quick_mission(), SequencerConfig(stream_s=60.0, heartbeat_lead_s=0.0))
    status = VehicleStatus(link_up=True, nav_state=4, nav_state_name="AUTO_LOITER", landed_state=1, prearm_ok=True)
    t, k, sent = 0.0, 0, []
    while t < 22.0:
        t += rng.uniform(0.001, 0.009)
        k += 1
        if k % 40 == 0:
            sent += [t for a in seq.on_status(status, t) if isinstance(a, SendSetpoint)]
        est = EstimatorState(t_us=round((30.0 + t) * 1e6), model="default", roll_rad=0.0, pitch_rad=0.0,
                             yaw_rate_rad_s=0.0, z_ned_m=0.0, vz_ned_m_s=0.0,
                             health=EstimatorHealth(initialised=True, healthy=True))
        sent += [t for a in seq.on_estimate(est, t) if isinstance(a, SendSetpoint)]
    assert seq.phase is Phase.STREAM
    window = [x for x in sent if 1.0 <= x < 21.0]
    assert 999 <= len(window) <= 1001
    # never more than one event late: the longest gap is the grid plus the longest event gap
    assert max(b - a for a, b in itertools.pairwise(sent)) < 0.02 + 0.009 + 1e-9
