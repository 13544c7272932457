"""What the controller reads from the bridge's per-source setpoint counts (setpoint_watch.py)."""

from __future__ import annotations

from schemas.messages import SetpointSourceStats, VehicleStatus
from services.controller.setpoint_watch import SetpointWatch

ME = "controller@1234abcd"


def _status(fwd: int, rej: int, last: str = "", holder: str = ME, age_ms: float = 3.0, rx_age_s: float = 0.01,
            listed: bool = True) -> VehicleStatus:
    mine = SetpointSourceStats(source=ME, forwarded=fwd, rejected=rej, last_rejection=last, arrival_age_ms=age_ms,
                               last_rx_age_s=rx_age_s)
    return VehicleStatus(link_up=True, setpoint_sources=[mine] if listed else [], setpoint_holder=holder)


def test_forwarded_setpoints_are_no_problem_and_confirm_the_stream():
    w = SetpointWatch(ME, window_s=1.0)
    for i in range(12):
        st = _status(fwd=50 * i, rej=0)
        w.on_status(i * 0.1, st, sent=50 * i)
    assert w.problem(st) == ""
    assert w.unconfirmed(1.2, st, streaming_for_s=1.2, stream_s=1.0) == ""


def test_most_refused_as_stale_names_the_clock_offset():
    w = SetpointWatch(ME, window_s=1.0)
    for i in range(12):
        st = _status(fwd=0, rej=50 * i, last="stale", age_ms=180.0)
        w.on_status(i * 0.1, st, sent=50 * i)
    p = w.problem(st)
    assert p.startswith("the bridge refused 500 of our setpoints in 1.0 s, forwarded 0") and "180 ms old" in p, p
    u = w.unconfirmed(3.0, st, streaming_for_s=3.0, stream_s=1.0)
    assert "refuses our setpoints (550 refused; last: stale: they arrive 180 ms old" in u, u


def test_unheard_setpoints_ask_whether_the_identity_may_publish():
    w = SetpointWatch(ME, window_s=1.0)
    for i in range(12):
        st = _status(0, 0, listed=False)
        w.on_status(i * 0.1, st, sent=50 * i)
    assert "heard 0 of our 500 setpoints" in w.problem(st)
    assert "heard none of our setpoints" in w.unconfirmed(3.0, st, 3.0, 1.0)
    assert w.unconfirmed(1.5, st, 1.5, 1.0).startswith("streaming; waiting")  # within the grace


def test_another_holder_is_named():
    w = SetpointWatch(ME, window_s=1.0)
    st = _status(fwd=5, rej=40, last="other_source", holder="controller@ffff0000")
    w.on_status(0.0, _status(0, 0), sent=0)
    w.on_status(1.0, st, sent=45)
    assert "held by controller@ffff0000" in w.problem(st)
    assert "held by another setpoint source: controller@ffff0000" in w.unconfirmed(3.0, st, 3.0, 1.0)


def test_a_bridge_that_reports_no_sources_is_never_a_problem():
    w = SetpointWatch(ME, window_s=1.0)
    st = VehicleStatus(link_up=True)
    for i in range(12):
        w.on_status(i * 0.1, st, sent=50 * i)
    assert w.problem(st) == "" and w.unconfirmed(9.0, st, 9.0, 1.0) == ""


def test_forget_starts_the_window_over():
    w = SetpointWatch(ME, window_s=1.0)
    for i in range(12):
        st = _status(fwd=0, rej=50 * i, last="stale")
        w.on_status(i * 0.1, st, sent=50 * i)
    w.forget()
    w.on_status(1.2, st, sent=600)
    assert w.problem(st) == ""


def test_the_answer_kept_between_statuses_follows_each_new_status_and_forget():
    """problem() is asked per estimate and kept per status: a new status or forget() judges afresh."""
    w = SetpointWatch(ME, window_s=1.0)
    for i in range(12):
        st = _status(fwd=50 * i, rej=0)
        w.on_status(i * 0.1, st, sent=50 * i)
    assert w.problem(st) == "" and w.problem(st) == ""
    for i in range(12, 24):  # from here on every setpoint is refused
        st = _status(fwd=550, rej=50 * (i - 11), last="stale")
        w.on_status(i * 0.1, st, sent=50 * i)
    assert w.problem(st).startswith("the bridge refused 500 of our setpoints"), w.problem(st)
    w.forget()
    assert w.problem(st) == ""  # nothing to judge until new statuses arrive


def test_more_under_our_name_than_we_sent_is_someone_speaking_as_us():
    """The issue's attack on an open mesh: a stream named as ours, stamped ahead at twice our rate, is
    forwarded while ours are refused as duplicates; the forwarded count alone looks healthy."""
    w = SetpointWatch(ME, window_s=1.0)
    for i in range(12):
        st = _status(fwd=100 * i, rej=45 * i, last="duplicate")
        w.on_status(i * 0.1, st, sent=50 * i)
    p = w.problem(st)
    assert p.startswith(f"someone else sends setpoints as {ME!r}: the bridge counted 1595 under our name "
                        "(1100 forwarded), we sent 550"), p
    # our own stream, each setpoint forwarded or refused once, a status a little behind: no alarm
    w = SetpointWatch(ME, window_s=1.0)
    for i in range(12):
        w.on_status(i * 0.1, st := _status(fwd=50 * i - 3, rej=2), sent=50 * i)
    assert w.problem(st) == ""
