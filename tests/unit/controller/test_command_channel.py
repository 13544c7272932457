"""The controller's command channel (pure): tokens, stale answers, the confirm window, backoff,
arm commands tracked until answered."""

from __future__ import annotations

from services.controller.command_channel import CommandChannel


def channel(**kw) -> CommandChannel:
    base = {"command_timeout_s": 3.0, "answer_grace_s": 4.0, "backoff_s": 0.5, "backoff_max_s": 2.0, "max_retries": 3}
    return CommandChannel(**(base | kw))


def test_one_command_in_flight_and_a_stale_answer_changes_nothing():
    ch = channel()
    assert ch.due(0.0)
    first = ch.send(0.0, "set_mode")
    second = ch.send(1.0, "set_mode")  # replaces the first
    assert not ch.due(1.0)
    assert ch.answered(first) is None and ch.pending is not None  # stale: still waiting for the second
    p = ch.answered(second)
    assert p is not None and (p.token, p.command, p.sent_t) == (second, "set_mode", 1.0)
    assert ch.pending is None and ch.due(1.0)


def test_no_answer_within_the_bridges_timeout_and_the_grace_is_overdue():
    ch = channel()
    ch.send(10.0, "arm")
    assert not ch.overdue(16.9) and ch.overdue(17.1)


def test_an_accepted_command_must_show_in_the_status_in_time():
    ch = channel()
    ch.answered(ch.send(0.0, "set_mode"))
    ch.accepted(0.1)
    assert not ch.due(0.2)  # waiting for the status to show it
    assert not ch.unconfirmed_for_too_long(2.5, 2.5) and ch.unconfirmed_for_too_long(2.7, 2.5)


def test_retries_back_off_doubling_to_the_limit_then_give_up():
    ch = channel(max_retries=4)
    delays = [ch.failed(0.0) for _ in range(5)]
    assert delays == [0.5, 1.0, 2.0, 2.0, None] and ch.retry == 5
    ch.new_round()
    assert ch.retry == 0 and ch.due(0.0)


def test_the_next_attempt_waits_for_its_backoff():
    ch = channel()
    ch.answered(ch.send(0.0, "arm"))
    assert ch.failed(1.0) == 0.5
    assert not ch.due(1.4) and ch.due(1.5)


def test_an_arm_command_stays_tracked_until_answered_even_when_dropped():
    ch = channel()
    arm = ch.send(0.0, "arm")
    ch.drop()  # the phase moved on (an abort): its answer will be stale
    assert ch.is_arm(arm) and ch.arm_unanswered() and ch.arm_in_flight(3.0, wait_s=4.0)
    assert not ch.arm_in_flight(5.0, wait_s=4.0)  # waited long enough
    assert ch.answered(arm) is None  # stale for the channel ...
    assert not ch.arm_unanswered() and ch.is_arm(arm)  # ... but the arm's answer is known now
    assert not ch.is_arm(ch.send(6.0, "disarm"))
