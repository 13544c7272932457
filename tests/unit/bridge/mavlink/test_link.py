"""Link bookkeeping (mavlink/link.py): heartbeat liveness, the autopilot's pin, MAVLink sequence
gaps, message rates, the TIMESYNC offset and the tick's schedule. Pure."""

from __future__ import annotations

import pytest

from services.px4 import mavlink as mav
from services.px4_bridge.mavlink.link import LinkMonitor, RateMeter, SeqTracker, TickSchedule, TimesyncEstimator


def _answer(ts: TimesyncEstimator, host_ns: int, rtt_ns: int, offset_ns: int) -> None:
    _, ts1 = ts.request(host_ns)
    ts.on_timesync(host_ns + rtt_ns // 2 - offset_ns, ts1, host_ns + rtt_ns)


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


def test_seq_tracker_counts_missing_messages_per_sender_with_wrap():
    s = SeqTracker()
    for q in (250, 251, 252):
        s.update((1, 1), q)
    assert s.gaps == 0
    s.update((1, 1), 255)  # 253, 254 missing
    s.update((1, 1), 1)  # 0 missing (wrap)
    assert s.gaps == 3
    s.update((1, 100), 7)  # another component starts its own sequence
    assert s.gaps == 3
    s.update((1, 1), 1)  # duplicate: not loss
    assert s.gaps == 3


def test_rate_meter():
    r = RateMeter()
    r.sample(0.0)
    for _ in range(250):
        r.count("HIGHRES_IMU")
    r.count("HEARTBEAT")
    rates = r.sample(1.0)
    assert rates == {"HIGHRES_IMU": 250.0, "HEARTBEAT": 1.0}
    assert r.sample(2.0) == {"HIGHRES_IMU": 0.0, "HEARTBEAT": 0.0}


def test_timesync_offset_from_the_lowest_rtt_and_answers_px4s_requests():
    ts = TimesyncEstimator()
    host0 = 1_700_000_000_000_000_000
    offset = host0 - 5_000_000_000  # PX4 booted 5 s before host0
    for i, rtt in enumerate((4_000_000, 400_000, 2_000_000)):
        sent = host0 + i * 1_000_000_000
        tc1, ts1 = ts.request(sent)
        assert tc1 == 0 and ts1 == sent
        px4 = sent + rtt // 2 - offset + (100_000 if rtt > 500_000 else 0)  # asymmetry on slow answers
        assert ts.on_timesync(px4, ts1, sent + rtt) is None
    assert ts.rtt_ns == 400_000 and ts.offset_ns == offset
    assert ts.px4_us(host0 // 1000) == 5_000_000
    # an answer to a request we never sent is ignored
    assert ts.on_timesync(123, 456, host0) is None and ts.answered == 3
    # PX4's own request gets (our time, its ts1) back
    assert ts.on_timesync(0, 999, host0) == (host0, 999)


def test_timesync_window_and_pending_limits_are_the_ones_given():
    ts = TimesyncEstimator(window=2, max_pending=3)
    host0, off = 1_700_000_000_000_000_000, 1_000_000_000
    _answer(ts, host0, 100_000, off)  # best RTT, then pushed out of the 2-answer window
    _answer(ts, host0 + 10**9, 900_000, off + 1_000)
    assert ts.rtt_ns == 100_000
    _answer(ts, host0 + 2 * 10**9, 800_000, off + 2_000)
    assert ts.rtt_ns == 800_000 and ts.offset_ns == off + 2_000
    first = ts.request(host0 + 3 * 10**9)[1]
    for i in range(3):
        ts.request(host0 + (4 + i) * 10**9)
    ts.on_timesync(5, first, first + 1000)  # its request is no longer among the last 3 pending
    assert ts.answered == 3


def test_timesync_restarts_after_the_host_clock_steps():
    ts = TimesyncEstimator()
    host0, off = 1_700_000_000_000_000_000, 1_000_000_000
    _answer(ts, host0, 100_000, off)  # a very good answer that would otherwise win for 10 answers
    step = -3_000_000_000  # the host clock steps back 3 s
    _answer(ts, host0 + 10**9 + step, 2_000_000, off + step)
    assert ts.offset_ns == off + step and ts.steps == 1
    _answer(ts, host0 + 2 * 10**9 + step, 1_000_000, off + step + 100_000)
    assert ts.offset_ns == off + step + 100_000 and ts.steps == 1  # ordinary jitter: no restart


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
