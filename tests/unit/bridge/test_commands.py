"""The command state machine (pure, simulated time): acks, PX4's double ack of DO_SET_MODE,
resends, timeouts, reason texts, heartbeat confirmation, parameters."""

from __future__ import annotations

import itertools
import math
import struct

import pytest

from services.px4 import mavlink as mav
from services.px4 import modes
from services.px4_bridge.commands import Transaction, plan_request, request_expired, stream_interval_spec

A, TR, DENIED, IN_PROGRESS = 0, 1, 2, 5


HOLD = modes.pack_custom_mode(4, 3)


OFFBOARD = modes.pack_custom_mode(6, 0)


DISARMED, ARMED = 0x1D, 0x9D


def spec(command: str, **kw):
    plan = plan_request(command, **kw)
    assert plan.spec is not None, plan.error
    return plan.spec


def run(tx: Transaction, t_end: float, dt: float = 0.01, t0: float = 0.0):
    """Poll until done or t_end; returns the sends made by polling."""
    sends, t = [], t0
    while not tx.done and t <= t_end:
        s = tx.poll(t)
        if s is not None:
            sends.append((t, s))
        t += dt
    return sends


def _raw_int(v: int) -> bytes:
    return struct.pack("<i", v)


def _requests(sends) -> list[float]:
    return [t for t, s in sends if s.kind == "request_heartbeat"]


def test_arm_accepted_and_confirmed_by_heartbeat():
    tx = Transaction(spec("arm"), 0.0)
    first = tx.start(0.0)
    assert first.kind == "command_long" and first.command == 400 and first.params[0] == 1.0
    assert first.params[1] == 0.0 and first.confirmation == 0
    tx.on_ack(400, A, 0.05)
    assert not tx.done  # waits for the heartbeat
    tx.on_heartbeat(DISARMED, HOLD, 0.3)  # stale heartbeat: not yet
    assert not tx.done
    tx.on_heartbeat(ARMED, HOLD, 1.3)
    assert tx.done and tx.outcome.ok
    assert tx.outcome.result_name == "ACCEPTED" and tx.outcome.acks == [0]
    assert "heartbeat confirms armed" in tx.outcome.message


def test_forced_arm_sends_the_magic_number():
    s = spec("arm", force=True)
    assert s.params[1] == 21196.0 and "forced" in s.what


def test_arm_refused_with_the_reason_text_that_trails_the_ack():
    tx = Transaction(spec("arm"), 0.0)
    tx.start(0.0)
    tx.on_ack(400, TR, 0.05)
    assert not tx.done  # grace for the reason text
    tx.on_statustext("Arming denied: Resolve system health failures first", 0.1)
    run(tx, 1.0, t0=0.1)
    o = tx.outcome
    assert o is not None and not o.ok and o.result == TR and o.result_name == "TEMPORARILY_REJECTED"
    assert o.message == ("PX4 refused arming (TEMPORARILY_REJECTED): "
                         "Arming denied: Resolve system health failures first")
    assert o.status_texts == ["Arming denied: Resolve system health failures first"]
    assert o.elapsed_s <= 0.4


def test_no_ack_resends_up_to_attempts_then_a_clear_timeout():
    tx = Transaction(spec("arm", timeout_s=3.0, attempts=3), 0.0)
    tx.start(0.0)
    sends = run(tx, 5.0)
    assert [s.confirmation for _, s in sends] == [1, 2]
    assert [round(t, 1) for t, _ in sends] == [1.0, 2.0]
    o = tx.outcome
    assert not o.ok and o.result == -1 and o.result_name == "TIMEOUT" and o.attempts == 3
    assert "no COMMAND_ACK for MAV_CMD_COMPONENT_ARM_DISARM after 3 attempt(s)" in o.message
    assert 2.99 <= o.elapsed_s <= 3.02


def test_ack_after_a_resend_finishes():
    tx = Transaction(spec("disarm", confirm=False), 0.0)
    tx.start(0.0)
    run(tx, 1.05)
    tx.on_ack(400, A, 1.1)
    assert tx.done and tx.outcome.ok and tx.outcome.attempts == 2


def test_acks_of_other_commands_are_ignored():
    tx = Transaction(spec("arm", confirm=False), 0.0)
    tx.start(0.0)
    tx.on_ack(176, A, 0.01)
    assert not tx.done
    tx.on_ack(400, A, 0.02)
    assert tx.done and tx.outcome.acks == [0]


def test_set_mode_waits_for_px4s_second_ack_the_real_verdict():
    tx = Transaction(spec("set_mode", mode="OFFBOARD"), 0.0)
    s = tx.start(0.0)
    assert s.command == 176 and s.params[:3] == (1.0, 6.0, 0.0)
    tx.on_ack(176, A, 0.01)  # the MAVLink receiver's ACCEPTED
    assert not tx.done
    tx.on_ack(176, TR, 0.02)  # the commander's verdict
    tx.on_statustext("Switching to Offboard is currently not available", 0.05)
    run(tx, 2.0, t0=0.05)
    o = tx.outcome
    assert not o.ok and o.result == TR and o.acks == [A, TR]
    assert "refused mode change to OFFBOARD (TEMPORARILY_REJECTED): Switching to Offboard" in o.message


def test_set_mode_double_accept_then_heartbeat_confirms():
    tx = Transaction(spec("set_mode", mode="hold"), 0.0)
    tx.start(0.0)
    tx.on_ack(176, A, 0.01)
    tx.on_ack(176, A, 0.02)
    assert not tx.done
    tx.on_heartbeat(DISARMED, OFFBOARD, 0.5)  # still the old mode
    assert not tx.done
    tx.on_heartbeat(DISARMED, HOLD, 1.5)
    assert tx.done and tx.outcome.ok and "confirms AUTO_LOITER" in tx.outcome.message


def test_set_mode_heartbeat_that_keeps_contradicting_is_a_failure():
    tx = Transaction(spec("set_mode", mode="OFFBOARD", timeout_s=3.0), 0.0)
    tx.start(0.0)
    tx.on_ack(176, A, 0.01)
    tx.on_ack(176, A, 0.02)
    for t in (0.5, 1.5, 2.5):
        tx.on_heartbeat(DISARMED, HOLD, t)
    run(tx, 4.0, t0=0.5)
    o = tx.outcome
    assert not o.ok and o.result == A
    assert "accepted mode change to OFFBOARD but its heartbeat still reports AUTO_LOITER" in o.message


def test_single_accept_is_final_after_the_verdict_window_or_an_earlier_heartbeat():
    tx = Transaction(spec("set_mode", mode="LAND"), 0.0)
    tx.start(0.0)
    tx.on_ack(176, A, 0.01)
    tx.on_heartbeat(ARMED, modes.pack_custom_mode(4, 6), 0.4)
    assert tx.done and tx.outcome.ok
    tx = Transaction(spec("set_mode", mode="LAND", confirm=False), 0.0)
    tx.start(0.0)
    tx.on_ack(176, A, 0.01)
    run(tx, 3.0, t0=0.01)
    assert tx.outcome.ok and 0.9 <= tx.outcome.elapsed_s <= 1.1


def test_accepted_but_never_confirmed_by_a_heartbeat_is_not_ok():
    tx = Transaction(spec("arm", timeout_s=2.0), 0.0)
    tx.start(0.0)
    tx.on_ack(400, A, 0.01)
    run(tx, 3.0, t0=0.01)
    o = tx.outcome
    assert not o.ok and o.result == A and o.result_name == "ACCEPTED"
    assert "PX4 accepted arming but no heartbeat from PX4 confirmed armed within 2.0 s" in o.message
    # the same for a mode change that only got the receiver's ACCEPTED
    tx = Transaction(spec("set_mode", mode="LAND", timeout_s=3.0), 0.0)
    tx.start(0.0)
    tx.on_ack(176, A, 0.01)
    run(tx, 4.0, t0=0.01)
    assert not tx.outcome.ok and "no heartbeat from PX4 confirmed AUTO_LAND" in tx.outcome.message


def test_without_heartbeat_confirmation_the_final_ack_decides():
    tx = Transaction(spec("arm", timeout_s=2.0, confirm=False), 0.0)
    tx.start(0.0)
    tx.on_ack(400, A, 0.01)
    assert tx.done and tx.outcome.ok and tx.outcome.message == "PX4 accepted arming"


def test_px4s_verdict_after_the_verdict_window_still_decides():
    tx = Transaction(spec("set_mode", mode="OFFBOARD", timeout_s=3.0), 0.0)
    tx.start(0.0)
    tx.on_ack(176, A, 0.01)  # the receiver's ACCEPTED
    run(tx, 1.2, t0=0.01)  # the 1 s verdict window passes: now confirming by heartbeat
    assert not tx.done and tx.state == "confirm"
    tx.on_heartbeat(ARMED, HOLD, 1.3)  # still HOLD
    tx.on_ack(176, TR, 1.5)  # the commander's verdict, late
    tx.on_statustext("Switching to Offboard is currently not available", 1.55)
    run(tx, 4.0, t0=1.5)
    o = tx.outcome
    assert not o.ok and o.result == TR and o.result_name == "TEMPORARILY_REJECTED" and o.acks == [A, TR]
    assert o.message == ("PX4 refused mode change to OFFBOARD (TEMPORARILY_REJECTED): "
                         "Switching to Offboard is currently not available")
    assert o.elapsed_s < 2.0


def test_a_late_accepted_verdict_still_needs_the_heartbeat():
    tx = Transaction(spec("set_mode", mode="HOLD", timeout_s=3.0), 0.0)
    tx.start(0.0)
    tx.on_ack(176, A, 0.01)
    run(tx, 1.2, t0=0.01)
    tx.on_ack(176, A, 1.3)
    assert not tx.done
    tx.on_heartbeat(DISARMED, HOLD, 1.6)
    assert tx.outcome.ok and tx.outcome.acks == [A, A]


def test_in_progress_waits_without_resending():
    tx = Transaction(spec("land", timeout_s=2.0, confirm=False), 0.0)
    tx.start(0.0)
    tx.on_ack(21, IN_PROGRESS, 0.1)
    sends = run(tx, 1.5, t0=0.1)
    assert sends == [] and not tx.done
    tx.on_ack(21, A, 1.6)
    assert tx.done and tx.outcome.ok and tx.outcome.acks == [IN_PROGRESS, A]
    tx = Transaction(spec("land", timeout_s=1.0, confirm=False), 0.0)
    tx.start(0.0)
    tx.on_ack(21, IN_PROGRESS, 0.1)
    run(tx, 2.0, t0=0.1)
    assert not tx.outcome.ok and tx.outcome.result == IN_PROGRESS


def test_texts_are_collected_only_while_the_command_runs():
    tx = Transaction(spec("disarm", confirm=False), 0.0)
    tx.start(0.0)
    tx.on_statustext("Disarmed by external command", 0.01)
    tx.on_ack(400, A, 0.02)
    tx.on_statustext("late", 0.03)
    assert tx.outcome.status_texts == ["Disarmed by external command"]


def test_land_confirms_auto_land_or_disarmed():
    s = spec("land")
    assert s.command == 21 and all(math.isnan(p) for p in s.params[3:])
    assert s.confirm(ARMED, modes.pack_custom_mode(4, 6)) and s.confirm(DISARMED, HOLD)
    assert not s.confirm(ARMED, OFFBOARD)


@pytest.mark.parametrize(("kw", "needle"), [
    ({"command": "fly"}, "unknown command 'fly'"),
    ({"command": "set_mode", "mode": "WARP"}, "unknown mode 'WARP'"),
    ({"command": "set_mode"}, "unknown mode None"),
    ({"command": "arm", "timeout_s": -1.0}, "timeout_s -1.0 must be positive"),
    ({"command": "arm", "timeout_s": 0.0}, "timeout_s 0.0 must be positive"),
    ({"command": "arm", "timeout_s": float("nan")}, "timeout_s nan must be a finite number"),
    ({"command": "arm", "timeout_s": float("inf")}, "must be a finite number"),
    ({"command": "arm", "timeout_s": 0.01}, "too short"),
    ({"command": "arm", "timeout_s": 61.0}, "timeout_s 61.0 is absurd for a vehicle command (at most 60 s)"),
    ({"command": "set_mode", "mode": "HOLD", "timeout_s": 3600.0}, "absurd"),
    ({"command": "arm", "param_value": float("nan")}, "arm: param_value nan must be a finite number"),
    ({"command": "get_param", "param_name": "NAV_RCL_ACT", "param_value": float("-inf")}, "finite number"),
    ({"command": "get_param"}, "param_name"),
    ({"command": "get_param", "param_name": "WAY_TOO_LONG_PARAM_NAME"}, "param_name"),
    ({"command": "set_param", "param_name": "MPC_XY_VEL_MAX"}, "finite number"),
    ({"command": "set_param", "param_name": "MPC_XY_VEL_MAX", "param_value": float("inf")}, "finite number"),
])
def test_bad_requests_give_clear_errors_not_exceptions(kw, needle):
    command = kw.pop("command")
    plan = plan_request(command, **kw)
    assert plan.spec is None and needle in plan.error


def test_get_param_decodes_px4s_bytewise_int32():
    tx = Transaction(spec("get_param", param_name="com_obl_rc_act"), 0.0)
    s = tx.start(0.0)
    assert s.kind == "param_request_read" and s.param_name == "COM_OBL_RC_ACT"
    tx.on_param_value("OTHER", _raw_int(9), mav.MAV_PARAM_TYPE_INT32, 0.01)
    assert not tx.done
    tx.on_param_value("COM_OBL_RC_ACT", _raw_int(-1), mav.MAV_PARAM_TYPE_INT32, 0.02)
    assert tx.outcome.ok and tx.outcome.param_value == -1.0 and tx.outcome.param_type == 6


def test_get_param_timeout_names_the_parameter():
    tx = Transaction(spec("get_param", param_name="NOPE", timeout_s=1.0), 0.0)
    tx.start(0.0)
    sends = run(tx, 2.0)
    assert len(sends) == 2 and all(s.kind == "param_request_read" for _, s in sends)
    assert not tx.outcome.ok and "no PARAM_VALUE for NOPE" in tx.outcome.message


def test_set_param_reads_the_type_first_then_sets_bytewise_and_checks_the_echo():
    tx = Transaction(spec("set_param", param_name="COM_OBL_RC_ACT", param_value=4), 0.0)
    assert tx.start(0.0).kind == "param_request_read"
    s = tx.on_param_value("COM_OBL_RC_ACT", _raw_int(0), mav.MAV_PARAM_TYPE_INT32, 0.01)
    assert s.kind == "param_set" and s.param_raw == _raw_int(4) and s.param_type == 6
    tx.on_param_value("COM_OBL_RC_ACT", _raw_int(4), mav.MAV_PARAM_TYPE_INT32, 0.02)
    assert tx.outcome.ok and tx.outcome.param_value == 4.0


def test_set_param_with_known_type_and_a_refusing_echo():
    tx = Transaction(spec("set_param", param_name="MPC_XY_VEL_MAX", param_value=5.5,
                          param_types={"MPC_XY_VEL_MAX": 9}), 0.0)
    s = tx.start(0.0)
    assert s.kind == "param_set" and s.param_raw == struct.pack("<f", 5.5)
    tx.on_param_value("MPC_XY_VEL_MAX", struct.pack("<f", 12.0), 9, 0.01)
    assert not tx.outcome.ok and "PX4 kept MPC_XY_VEL_MAX = 12" in tx.outcome.message


def test_set_param_non_integer_value_for_an_int_parameter_is_refused_before_sending():
    tx = Transaction(spec("set_param", param_name="NAV_RCL_ACT", param_value=1.5), 0.0)
    tx.start(0.0)
    assert tx.on_param_value("NAV_RCL_ACT", _raw_int(2), 6, 0.01) is None
    assert not tx.outcome.ok and "integer parameter" in tx.outcome.message


def test_stream_interval_spec():
    s = stream_interval_spec(105, "HIGHRES_IMU", 250.0)
    assert s.command == 511 and s.params[:2] == (105.0, 4000.0)
    assert stream_interval_spec(105, "HIGHRES_IMU", 0).params[1] == -1.0


def test_timeout_limits_are_inclusive():
    assert plan_request("arm", timeout_s=60.0).spec is not None
    assert plan_request("arm", timeout_s=0.1).spec is not None


def test_a_request_older_than_its_own_timeout_is_expired():
    now = 1_800_000_000_000_000
    assert request_expired(now - 2_900_000, 3.0, now) == ""
    assert request_expired(0, 3.0, now) == ""  # sender did not stamp it: nothing to check
    assert request_expired(now + 500_000, 3.0, now) == ""  # sender's clock a little ahead
    why = request_expired(now - 3_100_000, 3.0, now)
    assert why.startswith("expired before it could be sent: the request is 3.1 s old, its timeout_s is 3 s")


def test_an_accepted_arm_asks_for_a_heartbeat_every_period_until_one_confirms():
    s = spec("arm")
    tx = Transaction(s, 0.0)
    tx.start(0.0)
    assert _requests(run(tx, 0.5)) == []  # no ack yet: nothing to confirm, no request
    tx.on_ack(400, A, 0.5)
    sends = run(tx, 0.775, t0=0.5)  # polled every 10 ms
    times = _requests(sends)
    assert len(sends) == len(times)  # nothing else sent meanwhile (no resend of the command)
    assert times[0] == pytest.approx(0.5)  # at once after the ack
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert all(s.heartbeat_request_s - 1e-6 <= g <= s.heartbeat_request_s + 0.01 + 1e-6 for g in gaps), gaps
    assert len(times) == 6  # 0.5 .. 0.75 s every 50 ms
    tx.on_heartbeat(ARMED, HOLD, 0.81)  # PX4's answer to a request
    assert tx.done and tx.outcome.ok and "heartbeat confirms armed" in tx.outcome.message
    assert tx.outcome.attempts == 1  # the requests are not attempts of the command
    assert tx.poll(0.9) is None


def test_set_mode_asks_for_a_heartbeat_while_awaiting_the_verdict_and_while_confirming():
    tx = Transaction(spec("set_mode", mode="OFFBOARD"), 0.0)
    tx.start(0.0)
    tx.on_ack(176, A, 0.01)  # the receiver's ACCEPTED: "await_verdict"
    assert tx.state == "await_verdict"
    early = _requests(run(tx, 0.2, t0=0.01))
    assert early and early[0] == pytest.approx(0.01)
    tx.on_ack(176, A, 0.21)  # the commander's verdict: "confirm"
    assert tx.state == "confirm"
    later = _requests(run(tx, 0.4, t0=0.21))
    assert later and all(t >= 0.21 for t in later)
    tx.on_heartbeat(DISARMED, OFFBOARD, 0.41)
    assert tx.outcome.ok and tx.outcome.acks == [A, A] and tx.outcome.attempts == 1


def test_a_heartbeat_that_contradicts_keeps_the_requests_going_until_the_confirm_timeout():
    tx = Transaction(spec("arm", timeout_s=3.0), 0.0)
    tx.start(0.0)
    tx.on_ack(400, A, 0.0)
    tx.on_heartbeat(DISARMED, HOLD, 0.05)  # an answer, but still disarmed
    sends = run(tx, 3.5, t0=0.05)
    times = _requests(sends)
    assert times and times[-1] < tx.spec.confirm_timeout_s + 1e-9
    assert len(times) == pytest.approx(tx.spec.confirm_timeout_s / tx.spec.heartbeat_request_s, abs=2)
    assert not tx.outcome.ok and "its heartbeat still reports disarmed" in tx.outcome.message


@pytest.mark.parametrize("case", ["no_confirmation", "requests_off", "refused", "param", "in_progress"])
def test_no_heartbeat_requests_when_nothing_is_to_be_confirmed(case):
    if case == "no_confirmation":
        tx = Transaction(spec("set_mode", mode="HOLD", confirm=False), 0.0)
        tx.start(0.0)
        tx.on_ack(176, A, 0.01)  # await_verdict, but no heartbeat confirmation wanted
    elif case == "requests_off":
        s = spec("arm")
        s.heartbeat_request_s = 0.0
        tx = Transaction(s, 0.0)
        tx.start(0.0)
        tx.on_ack(400, A, 0.01)
    elif case == "refused":
        tx = Transaction(spec("arm"), 0.0)
        tx.start(0.0)
        tx.on_ack(400, TR, 0.01)  # waiting for the reason text ("grace")
    elif case == "param":
        tx = Transaction(spec("get_param", param_name="NOPE", timeout_s=1.0), 0.0)
        tx.start(0.0)
    else:
        tx = Transaction(spec("land", timeout_s=1.0), 0.0)
        tx.start(0.0)
        tx.on_ack(21, IN_PROGRESS, 0.01)
    sends = run(tx, 3.5, t0=0.01)
    assert _requests(sends) == []
    assert tx.done
