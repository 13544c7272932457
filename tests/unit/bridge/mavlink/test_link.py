"""Link bookkeeping (mavlink/link.py): heartbeat liveness, the autopilot's pin, message rates and the
tick's schedule. Pure."""

from __future__ import annotations

import pytest

from services.px4 import mavlink as mav
from services.px4_bridge.mavlink.link import LinkMonitor, RateMeter, TickSchedule


def test_link_monitor_lost_after_timeout_and_reconnect_counted():
    lm = LinkMonitor(timeout_s=3.0)
    assert lm.check(10.0) is None and not lm.up
    assert lm.on_heartbeat(0.0) == "up"
    assert lm.on_heartbeat(1.0) is None
    assert lm.check(3.9) is None
    assert lm.check(4.01) == "lost" and not lm.up
    assert lm.check(5.0) is None  # reported once
    assert lm.on_heartbeat(6.0) == "reconnected" and lm.reconnects == 1 and lm.losses == 1


def test_link_monitor_stays_up_through_lost_heartbeats_while_the_autopilot_streams():
    lm = LinkMonitor(timeout_s=3.0)
    lm.on_message(0.0)
    assert not lm.up  # only a heartbeat brings the link up
    assert lm.on_heartbeat(0.0) == "up"
    for k in range(1, 50):  # heartbeats lost for 5 s, the IMU stream on
        lm.on_message(k * 0.1)
        assert lm.check(k * 0.1) is None
    assert lm.heartbeat_age(4.9) == pytest.approx(4.9)
    assert lm.check(8.0) == "lost"  # then silence


def test_rate_meter():
    r = RateMeter()
    r.sample(0.0)
    for _ in range(250):
        r.count("HIGHRES_IMU")
    r.count("HEARTBEAT")
    rates = r.sample(1.0)
    assert rates == {"HIGHRES_IMU": 250.0, "HEARTBEAT": 1.0}
    assert r.sample(2.0) == {"HIGHRES_IMU": 0.0, "HEARTBEAT": 0.0}


def test_the_autopilot_is_learnt_from_its_first_heartbeat_and_others_are_dropped():
    from services.px4_bridge.mavlink.link import Admit, AutopilotPin

    pin = AutopilotPin(None, component=1)
    px4 = (mav.MAV_AUTOPILOT_PX4, mav.MAV_TYPE_QUADROTOR)
    assert pin.admit(1, 1) is Admit.OTHER_SYSTEM  # not a heartbeat: nothing learnt
    assert pin.admit(255, 190, (mav.MAV_AUTOPILOT_INVALID, mav.MAV_TYPE_GCS)) is Admit.OTHER_SYSTEM  # a GCS
    assert pin.admit(1, 2, px4) is Admit.OTHER_SYSTEM  # another component (a camera, say)
    assert pin.admit(1, 1, px4) is Admit.FOUND and pin.system == 1
    assert pin.admit(1, 1, px4) is Admit.ACCEPT and pin.admit(1, 1) is Admit.ACCEPT
    assert pin.admit(2, 1, px4) is Admit.OTHER_SYSTEM  # a second autopilot later never takes over


def test_a_configured_autopilot_is_never_relearnt():
    from services.px4_bridge.mavlink.link import Admit, AutopilotPin

    pin = AutopilotPin(3, component=1)
    assert pin.admit(1, 1, (mav.MAV_AUTOPILOT_PX4, mav.MAV_TYPE_QUADROTOR)) is Admit.OTHER_SYSTEM
    assert pin.admit(3, 1) is Admit.ACCEPT


def test_the_reason_nothing_can_be_sent():
    link = LinkMonitor(timeout_s=3.0)
    assert link.down_reason(0.0) == "no PX4 heartbeat received yet"
    assert link.on_heartbeat(1.0) == "up" and link.down_reason(1.5) == ""
    assert link.check(4.5) == "lost"
    assert link.down_reason(5.0) == "no PX4 heartbeat for 4.0 s"


def test_the_tick_runs_each_job_on_its_own_grid():
    s = TickSchedule(0.0, heartbeat_period_s=1.0, timesync_period_s=1.0, status_rate_hz=10.0)
    assert s.due(0.0, link_up=False) == ["heartbeat", "counters", "status"]  # no TIMESYNC without a link
    assert s.due(0.02, link_up=True) == ["timesync"]
    runs = {"heartbeat": 0, "timesync": 0, "counters": 0, "status": 0}
    for k in range(2, 500):  # 50 Hz for 10 s
        for job in s.due(k * 0.02, link_up=True):
            runs[job] += 1
    assert runs == {"heartbeat": 9, "timesync": 9, "counters": 9, "status": 99}
    # a stalled host: one heartbeat and one status when it comes back, never a burst
    assert s.due(30.0, link_up=True) == ["heartbeat", "timesync", "counters", "status"]
    assert s.due(30.02, link_up=True) == []
    # a status sent out of turn pushes the next periodic one a period later
    s.status_sent(30.05)
    assert "status" not in s.due(30.1, link_up=True)
    assert s.due(30.16, link_up=True) == ["status"]
