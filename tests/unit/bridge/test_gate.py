"""The setpoint safety gate (gate.py): every rejection reason, staleness, duplicates, clock steps,
and one source holding the vehicle at a time. Pure."""

from __future__ import annotations

import math

import pytest

from services.px4_bridge.gate import GateConfig, SetpointGate
from services.px4_bridge.mavlink.setpoints import attitude_target_fields
from tests.support.builders import NOW_US as NOW
from tests.support.builders import attitude_setpoint as att
from tests.support.builders import position_setpoint as pos

NAN, INF = float("nan"), float("inf")


def test_a_good_setpoint_passes_and_is_counted_as_forwarded():
    g = SetpointGate()
    v = g.check_attitude(att(), NOW)
    assert v.ok and v.command.thrust == 0.5 and v.command.q_wxyz == (1.0, 0.0, 0.0, 0.0)
    assert g.forwarded == 1 and g.rejections == {}


@pytest.mark.parametrize(("kw", "reason"), [
    ({"q_wxyz": (NAN, 0.0, 0.0, 0.0)}, "non_finite"),
    ({"q_wxyz": (1.0, INF, 0.0, 0.0)}, "non_finite"),
    ({"thrust": NAN}, "non_finite"),
    ({"thrust": None, "thrust_body": (0.0, NAN, -0.5)}, "non_finite"),
    ({"body_rates_frd_rad_s": (0.0, 0.0, INF)}, "non_finite"),
    ({"q_wxyz": (1.01, 0.0, 0.0, 0.0)}, "quaternion_norm"),
    ({"q_wxyz": (0.0, 0.0, 0.0, 0.0)}, "quaternion_norm"),
    ({"q_wxyz": (0.5, 0.5, 0.5, 0.6)}, "quaternion_norm"),
    ({"thrust": None}, "thrust_missing"),
    ({"thrust": 0.5, "thrust_body": (0.0, 0.0, -0.5)}, "thrust_ambiguous"),
    ({"thrust": 1.0001}, "thrust_range"),
    ({"thrust": -0.01}, "thrust_range"),
    ({"thrust": None, "thrust_body": (0.0, 0.0, -1.5)}, "thrust_body_range"),
    ({"thrust": None, "thrust_body": (1.2, 0.0, -0.5)}, "thrust_body_range"),
    # every component within [-1, 1] but more than full thrust in total
    ({"thrust": None, "thrust_body": (0.9, 0.9, 0.9)}, "thrust_body_range"),
    ({"thrust": None, "thrust_body": (0.8, 0.0, -0.8)}, "thrust_body_range"),
    ({"thrust": None, "thrust_body": (-1.0, 1.0, -1.0)}, "thrust_body_range"),
    # pushing the vehicle down: upward thrust is negative z
    ({"thrust": None, "thrust_body": (0.0, 0.0, 0.5)}, "thrust_body_direction"),
    ({"thrust": None, "thrust_body": (0.1, 0.0, 1e-6)}, "thrust_body_direction"),
    ({"body_rates_frd_rad_s": (0.0, 0.0, 100.0)}, "body_rates_range"),
    ({"t_us": NOW - 100_001}, "stale"),
    ({"t_us": NOW - 10_000_000}, "stale"),
    ({"t_us": 0}, "stale"),
    ({"t_us": NOW + 20_001}, "future"),
])
def test_bad_attitude_setpoints_are_rejected_with_their_reason(kw, reason):
    g = SetpointGate()
    v = g.check_attitude(att(**kw), NOW)
    assert not v.ok
    assert v.reason == reason, v.detail
    assert g.rejections == {reason: 1} and g.forwarded == 0


def test_quaternion_within_tolerance_is_normalised():
    g = SetpointGate()
    v = g.check_attitude(att(q_wxyz=(1.0009, 0.0, 0.0, 0.0)), NOW)
    assert v.ok
    assert math.isclose(math.sqrt(sum(c * c for c in v.command.q_wxyz)), 1.0, abs_tol=1e-12)
    v = g.check_attitude(att(t_us=NOW - 1000, q_wxyz=(0.7, 0.0, 0.0, 0.7)), NOW)  # |q| = 0.98995: beyond
    assert not v.ok and v.reason == "quaternion_norm"


def test_tolerance_and_deadline_are_configurable():
    g = SetpointGate(GateConfig(deadline_s=0.5, quaternion_tolerance=0.02))
    assert g.check_attitude(att(t_us=NOW - 400_000, q_wxyz=(1.015, 0, 0, 0)), NOW).ok


def test_boundaries_are_inclusive():
    g = SetpointGate()
    assert g.check_attitude(att(t_us=NOW - 100_000, thrust=1.0), NOW).ok
    assert g.check_attitude(att(t_us=NOW - 99_000, thrust=0.0), NOW).ok
    assert g.check_attitude(att(t_us=NOW + 20_000, thrust_body=(0.0, 0.0, -1.0), thrust=None), NOW).ok


@pytest.mark.parametrize("tb", [(0.0, 0.0, -1.0), (0.6, 0.0, -0.8), (0.0, -0.8, -0.6), (0.0, 0.0, 0.0),
                                (0.0, 0.0, -0.0), (0.3, 0.0, 0.0)])
def test_thrust_body_up_to_full_thrust_and_not_downwards_passes(tb):
    g = SetpointGate()
    v = g.check_attitude(att(thrust=None, thrust_body=tb), NOW)
    assert v.ok, v.detail
    assert attitude_target_fields(v.command)["thrust_body"] == tb


def test_host_clock_step_back_does_not_refuse_every_setpoint_as_a_duplicate():
    g = SetpointGate()
    assert g.check_attitude(att(t_us=NOW - 1000), NOW).ok
    step = 10_000_000  # the host clock steps back 10 s (NTP, a manual date)
    now2 = NOW - step
    fresh = att(t_us=now2 - 1000, thrust=0.4)
    v = g.check_attitude(fresh, now2)
    assert v.ok, v.detail
    assert g.clock_resets == 1
    # still: each setpoint at most once, and never an older one after a newer
    assert g.check_attitude(fresh, now2 + 500).reason == "duplicate"
    assert g.check_attitude(att(t_us=now2 - 2000), now2 + 500).reason == "duplicate"
    assert g.check_attitude(att(t_us=now2), now2 + 500).ok
    # a setpoint stamped before the step is now from the future
    assert g.check_attitude(att(t_us=NOW - 500), now2 + 1000).reason == "future"
    assert g.clock_resets == 1


def test_a_small_step_back_never_lets_a_setpoint_through_twice():
    g = SetpointGate()
    sent = att(t_us=NOW - 10_000)
    assert g.check_attitude(sent, NOW).ok
    assert g.check_attitude(att(t_us=NOW), NOW).ok
    now2 = NOW - 25_000  # back 25 ms: the last sent is 25 ms ahead (beyond the 20 ms skew)
    v = g.check_attitude(sent, now2)  # the earlier one, delivered again: 15 ms ahead, within the skew
    assert not v.ok and v.reason == "duplicate", v
    assert g.check_attitude(att(t_us=now2 - 1000), now2).ok
    assert g.clock_resets == 1


def test_each_setpoint_is_sent_at_most_once_and_never_an_older_one():
    g = SetpointGate()
    sp = att(t_us=NOW - 3000)
    assert g.check_attitude(sp, NOW).ok
    again = g.check_attitude(sp, NOW + 1000)
    assert not again.ok and again.reason == "duplicate"
    older = g.check_attitude(att(t_us=NOW - 4000), NOW + 1000)
    assert not older.ok and older.reason == "duplicate"
    assert g.check_attitude(att(t_us=NOW - 2000), NOW + 1000).ok
    assert g.forwarded == 2 and g.rejections == {"duplicate": 2}


def test_attitude_and_position_streams_are_independent():
    g = SetpointGate()
    assert g.check_attitude(att(t_us=NOW - 1000), NOW).ok
    assert g.check_position(pos(t_us=NOW - 2000), NOW).ok


def test_link_down_rejects_even_a_good_setpoint():
    g = SetpointGate()
    v = g.check_attitude(att(), NOW, link_up=False)
    assert not v.ok and v.reason == "link_down"


@pytest.mark.parametrize(("kw", "reason"), [
    ({"x_ned_m": NAN}, "non_finite"),
    ({"yaw_rad": INF}, "non_finite"),
    ({"vz_ned_m_s": NAN}, "non_finite"),
    ({"z_ned_m": -20_000.0}, "position_range"),
    ({"vx_ned_m_s": 80.0}, "velocity_range"),
    ({"yaw_rad": 100.0}, "yaw_range"),
    ({"t_us": NOW - 200_000}, "stale"),
    ({"t_us": NOW + 1_000_000}, "future"),
])
def test_bad_position_setpoints_are_rejected(kw, reason):
    g = SetpointGate()
    v = g.check_position(pos(**kw), NOW)
    assert not v.ok and v.reason == reason


def test_a_source_stamping_ahead_of_the_clock_never_makes_anothers_setpoints_duplicates():
    # the attack: 250 Hz stamped 15 ms ahead, interleaved with the controller's own stream
    g = SetpointGate(GateConfig(handover_s=0.0))  # no holder rule: judge only the stamps
    ours = theirs = 0
    for i in range(250):
        now = NOW + i * 4000
        theirs += g.check_attitude(att(t_us=now + 15_000, source="attacker"), now).ok
        ours += g.check_attitude(att(t_us=now - 300, source="controller@1"), now + 10).ok
    assert ours == 250 and theirs == 250
    assert g.sources["controller@1"].rejected == 0


def test_one_source_holds_the_vehicle_and_a_second_is_refused_until_it_falls_silent():
    g = SetpointGate(GateConfig(handover_s=0.5))
    assert g.check_attitude(att(t_us=NOW - 100, source="controller@a"), NOW).ok
    v = g.check_attitude(att(t_us=NOW - 50, source="controller@b"), NOW + 10)
    assert not v.ok and v.reason == "other_source" and "controller@a" in v.detail
    assert g.holder == "controller@a"
    # the holder keeps streaming: the other stays refused
    for i in range(1, 50):
        now = NOW + i * 20_000
        assert g.check_attitude(att(t_us=now - 100, source="controller@a"), now).ok
        assert g.check_attitude(att(t_us=now - 90, source="controller@b"), now + 5).reason == "other_source"
    # the holder falls silent for longer than handover_s: the other one takes over, once
    later = NOW + 49 * 20_000 + 510_000
    assert g.check_attitude(att(t_us=later - 100, source="controller@b"), later).ok
    assert g.holder == "controller@b" and g.handovers == 1
    assert g.check_attitude(att(t_us=later + 900, source="controller@a"), later + 1000).reason == "other_source"


def test_each_source_is_reported_with_its_counts_and_how_old_its_setpoints_arrive():
    g = SetpointGate()
    for i in range(40):
        now = NOW + i * 4000
        g.check_attitude(att(t_us=now - 400, source="controller@a"), now)
        g.check_attitude(att(t_us=now - 180_000, source="skewed@b"), now)  # a host clock 180 ms behind
    a, b = g.source_stats(NOW + 40 * 4000)
    assert (a.source, a.forwarded, a.rejected, a.arrival_age_ms) == ("controller@a", 40, 0, 0.4)
    assert (b.source, b.forwarded, b.rejected, b.last_rejection) == ("skewed@b", 0, 40, "stale")
    assert b.arrival_age_ms == 180.0


def test_sources_tracked_are_bounded_and_the_holder_is_never_forgotten():
    g = SetpointGate()
    assert g.check_attitude(att(source="controller@a"), NOW).ok
    for i in range(200):
        g.check_attitude(att(t_us=NOW - 4000, source=f"junk{i}" * 40), NOW + i)  # long names are cut too
    assert len(g.sources) <= 16 and "controller@a" in g.sources
    assert all(len(s) <= 80 for s in g.sources)
