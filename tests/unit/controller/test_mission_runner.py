"""The mission runner (services/controller/mission_runner.py): steps, settling, timeouts."""

import math

from services.controller.mission import mission_from_dict
from services.controller.mission_runner import MissionRunner


def _mission():
    return mission_from_dict({"steps": [{"takeoff": 3.0}, {"hold": 2.0}, {"altitude": 5.0}, {"land": True}]})


def test_a_target_must_stay_settled_before_the_next_step():
    r = MissionRunner(_mission(), settle_s=0.5)
    assert r.step is None and r.target_m() is None
    r.enter(0.0, 0, height_m=0.0)
    assert r.step.kind == "takeoff" and r.target_m() == 3.0 and r.from_alt_m == 0.0
    assert r.next_index(1.0, 1.5, -1.0) is None  # climbing
    assert r.next_index(2.0, 3.0, 0.0) is None  # at the target: settling starts
    assert r.next_index(2.3, 3.5, 0.0) is None  # left the band: settling starts again
    assert r.next_index(2.4, 3.0, 0.0) is None
    assert r.next_index(2.89, 3.0, 0.0) is None
    assert r.next_index(2.9, 3.0, 0.0) == 1
    r.enter(2.9, 1, height_m=3.0)
    assert r.completed == 1 and r.step.kind == "hold" and r.target_m() == 3.0  # a hold keeps the last target
    assert r.next_index(4.8, 3.0, 0.0) is None
    assert r.next_index(4.9, 3.0, 0.0) == 2
    r.enter(4.9, 2, height_m=3.0)
    assert r.target_m() == 5.0 and r.from_alt_m == 3.0 and r.failure == ""


def test_a_step_that_never_settles_fails_the_mission_and_lands():
    r = MissionRunner(_mission(), settle_s=0.5)
    r.enter(0.0, 0, height_m=0.0)
    timeout = r.step.auto_timeout_s(0.0)  # 15 s + 3 m at 0.5 m/s
    assert timeout == 21.0
    assert r.next_index(timeout - 0.1, 2.0, 0.0) is None
    assert r.next_index(timeout + 0.1, 2.0, 0.0) == r.last_index == 3
    assert r.failure == "step 1 (takeoff 3 m) not settled within 21 s (at 2.00 m)"
    r.enter(timeout + 0.1, 3, height_m=2.0)
    assert r.step.kind == "land" and r.completed == 0  # a jump is not a completed step
    assert r.next_index(100.0, 0.0, 0.0) is None  # landing is the sequencer's


def test_a_goto_moves_the_point_axis_by_axis_and_settles_on_both_position_and_height():
    m = mission_from_dict({"position_hold": True, "steps": [
        {"takeoff": 3.0}, {"goto": {"north_m": 3.0, "east_m": 2.0}}, {"goto": {"east_m": -1.0, "up_m": 5.0}},
        {"hold": 1.0}]})
    r = MissionRunner(m, settle_s=0.5)
    r.enter(0.0, 0, height_m=0.0)
    assert r.target_north_east_m() == (0.0, 0.0)  # the take-off point before any goto
    r.enter(5.0, 1, height_m=3.0)
    assert r.target_north_east_m() == (3.0, 2.0) and r.target_m() == 3.0 and r.move_m == math.hypot(3, 2)
    assert r.step.auto_timeout_s(r.from_alt_m, r.move_m) == 15.0 + math.hypot(3, 2) / 0.5
    # height settled but 0.5 m short in north: not settled; then on the point but still moving
    assert r.next_index(6.0, 3.0, 0.0, (-0.5, 0.0), 0.0) is None
    assert r.next_index(7.0, 3.0, 0.0, (0.02, -0.03), 0.4) is None
    assert r.next_index(8.0, 3.0, 0.0, (0.02, -0.03), 0.1) is None
    assert r.next_index(8.5, 3.0, 0.0, (0.02, -0.03), 0.1) == 2
    r.enter(8.5, 2, height_m=3.0)
    # north kept from the first goto, east and height from this one
    assert r.target_north_east_m() == (3.0, -1.0) and r.target_m() == 5.0
    r.enter(20.0, 3, height_m=5.0)
    assert r.target_north_east_m() == (3.0, -1.0) and r.target_m() == 5.0  # a hold keeps both


def test_a_goto_that_never_arrives_fails_the_mission():
    m = mission_from_dict({"position_hold": True, "steps": [{"takeoff": 3.0}, {"goto": {"north_m": 10.0}}]})
    r = MissionRunner(m, settle_s=0.5)
    r.enter(0.0, 0, height_m=0.0)
    r.enter(5.0, 1, height_m=3.0)
    timeout = 15.0 + 10.0 / 0.5
    assert r.next_index(5.0 + timeout - 0.1, 3.0, 0.0, (-4.0, 0.0), 0.0) is None
    assert r.next_index(5.0 + timeout + 0.1, 3.0, 0.0, (-4.0, 0.0), 0.0) == r.last_index
    assert "step 2 (goto north 10 m) not settled within 35 s" in r.failure


def test_a_failure_jump_keeps_the_last_point_flown_not_a_skipped_steps():
    m = mission_from_dict({"position_hold": True, "steps": [
        {"takeoff": 3.0}, {"goto": {"north_m": 3.0}}, {"goto": {"north_m": 0.0, "up_m": 6.0}}]})
    r = MissionRunner(m, settle_s=0.5)
    r.enter(0.0, 0, height_m=0.0)
    r.enter(5.0, 1, height_m=3.0)
    assert r.next_index(100.0, 3.0, 0.0, (-2.0, 0.0), 0.0) == r.last_index  # never arrived
    r.enter(100.0, r.last_index, height_m=3.0)
    assert r.step.kind == "land"
    assert r.target_north_east_m() == (3.0, 0.0) and r.target_m() == 3.0  # not the skipped goto's
