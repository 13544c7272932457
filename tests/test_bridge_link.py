"""The bridge's link core (services/px4_bridge/mavlink/link.py): why the link is down, the tick's schedule."""

from services.px4_bridge.mavlink.link import LinkMonitor, TickSchedule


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
