"""How the controller lets go (services/controller/closing.py): the FAILSAFE (LAND while OFFBOARD,
PX4 landing watched, the pilot never overridden), stopping in each phase, and an arm command in
flight when stopping or aborting (waited for, disarmed again). Directly on :class:`Failsafe` and
:class:`Closing` first, then through the sequencer against the scripted PX4."""

from __future__ import annotations

import math

from schemas.enums import LandedState
from schemas.messages import VehicleCommandResult, VehicleStatus
from services.controller.actions import SendCommand
from services.controller.closing import Abort, Closing, Command, EnterDisarm, EnterFailsafe, Failsafe, Finish, Say
from services.controller.command_channel import CommandChannel
from services.controller.sequencer import Phase
from tests.unit.controller.sequencer_rig import (
    Reply,
    ScriptedPX4,
    in_flight,
    make,
    px4_landing_seen,
    quick_mission,
    stop_when,
)

AIR, GROUND = LandedState.IN_AIR, LandedState.ON_GROUND


def _channel() -> CommandChannel:
    return CommandChannel(command_timeout_s=3.0, answer_grace_s=4.0, backoff_s=0.5, backoff_max_s=2.0, max_retries=8)


def _st(mode: str = "OFFBOARD", armed: bool = True, landed: int = AIR, link_up: bool = True) -> VehicleStatus:
    return VehicleStatus(link_up=link_up, armed=armed, nav_state_name=mode, landed_state=landed)


def _failsafe(watch_s: float = 60.0) -> tuple[Failsafe, CommandChannel]:
    fs, ch = Failsafe(status_timeout_s=3.0, confirm_timeout_s=2.5, watch_s=watch_s), _channel()
    ch.send(0.0, "arm")
    assert fs.enter("estimate stale", ch) == "estimate stale: stopped offboard control, commanding PX4 to LAND"
    assert ch.pending is None  # what was in flight no longer matters
    return fs, ch


def _step(fs: Failsafe, ch: CommandChannel, now: float, status: VehicleStatus | None, age_s: float = 0.1,
          landed_while_armed: bool = False, height_m: float = 5.0):
    return fs.step(now, status, age_s, True, landed_while_armed, height_m, ch)


def test_failsafe_commands_land_while_offboard():
    fs, ch = _failsafe()
    assert _step(fs, ch, 1.0, _st()) == Command("land")
    assert _step(fs, ch, 1.0, None, age_s=math.inf) == Command("land")  # no status yet: nothing says otherwise


def test_failsafe_watches_px4_landing_and_says_whose_land_it_is():
    fs, ch = _failsafe()
    ch.send(1.0, "land")
    said = _step(fs, ch, 1.2, _st("AUTO_LAND"))
    assert said == Say("estimate stale; PX4 accepted LAND and lands by itself (mode AUTO_LAND); watching until it "
                       "disarms")
    assert ch.pending is None  # its answer no longer matters
    other, ch2 = _failsafe()
    assert _step(other, ch2, 1.2, _st("AUTO_LAND")) == Say(
        "estimate stale; PX4 is landing by itself (mode AUTO_LAND); watching until it disarms")


def test_failsafe_watch_ends_landed_and_disarmed_or_after_watch_s():
    fs, ch = _failsafe(watch_s=5.0)
    fs.accepted("land")
    _step(fs, ch, 1.0, _st("AUTO_LAND"))
    assert isinstance(_step(fs, ch, 6.0, _st("AUTO_LAND")), Say)
    assert _step(fs, ch, 6.1, _st("AUTO_LAND")) == Finish(
        "estimate stale; PX4 accepted LAND and lands by itself (mode AUTO_LAND); still armed after 5 s")
    fs, ch = _failsafe()
    _step(fs, ch, 1.0, _st("AUTO_LAND"))
    assert _step(fs, ch, 9.0, _st("AUTO_LAND", armed=False, landed=GROUND), height_m=0.2) == Finish(
        "estimate stale; PX4 is landing by itself (mode AUTO_LAND); landed and disarmed")
    fs, ch = _failsafe(watch_s=0.0)
    assert _step(fs, ch, 1.0, _st("AUTO_LAND")) == Finish(
        "estimate stale; PX4 is landing by itself (mode AUTO_LAND)")  # no watch: done at once


def test_failsafe_never_commands_against_another_mode_or_a_disarm():
    fs, ch = _failsafe()
    assert _step(fs, ch, 1.0, _st("POSCTL")) == Finish(
        "estimate stale; PX4/pilot has control (mode POSCTL): stopped commanding")
    # disarmed high up without PX4 landing first: a disarm in the air, not a landing
    assert _step(fs, ch, 1.0, _st("OFFBOARD", armed=False, landed=GROUND)) == Finish(
        "estimate stale; PX4 disarmed the vehicle (mode OFFBOARD)")


def test_failsafe_land_accepted_without_a_status_to_confirm_it_is_not_sent_again():
    fs, ch = _failsafe()
    ch.send(1.0, "land")
    ch.answered(ch.pending.token)
    ch.accepted(1.1)
    assert _step(fs, ch, 3.0, _st(), age_s=5.0) == Command("land")  # within the confirm window
    assert _step(fs, ch, 3.7, _st(), age_s=5.0) == Finish(
        "estimate stale; PX4 accepted LAND, not confirmed: no vehicle status for 5.0 s")
    assert fs.gave_up(8, "busy") == "estimate stale; gave up commanding LAND after 8 retries: busy"


def _closing(armed_by_us: bool = False) -> tuple[Closing, CommandChannel]:
    c, ch = Closing(arm_answer_wait_s=4.0), _channel()
    ch.send(1.0, "arm")
    c.begin("controller stopped (SIGTERM) during ARM", armed_by_us, ch)
    assert c.active and ch.pending is None
    return c, ch


def test_closing_waits_for_the_arm_in_flight_then_lets_go_if_px4_did_not_arm():
    c, ch = _closing()
    assert c.step(2.0, _st("OFFBOARD", armed=False, landed=GROUND), False, False, ch, in_disarm=False) == [
        Say("controller stopped (SIGTERM) during ARM: waiting up to 4 s for the answer to the arm command in flight "
            "(disarming if PX4 armed)")]
    assert c.step(5.5, _st("OFFBOARD", armed=False, landed=GROUND), False, False, ch, in_disarm=False) == [
        Abort("controller stopped (SIGTERM) during ARM")]
    assert c.note == ("no answer to the arm command in flight within 4 s; the status shows the vehicle disarmed")


def test_closing_disarms_again_once_px4_armed_and_lets_go_once_disarmed():
    c, ch = _closing(armed_by_us=True)
    on_ground = _st("OFFBOARD", armed=True, landed=GROUND)
    assert c.step(2.0, on_ground, True, True, ch, in_disarm=False) == [
        EnterDisarm("controller stopped (SIGTERM) during ARM; PX4 accepted the arm command: disarming it again"),
        Command("disarm")]
    assert c.step(2.1, on_ground, True, True, ch, in_disarm=True) == [Command("disarm")]
    assert c.step(3.0, _st("OFFBOARD", armed=False, landed=GROUND), True, True, ch, in_disarm=True) == [
        Abort("controller stopped (SIGTERM) during ARM")]
    assert c.final_reason(c.reason, True) == ("controller stopped (SIGTERM) during ARM; PX4 accepted the arm "
                                              "command: disarmed it again")


def test_closing_in_the_air_is_a_failsafe_not_a_disarm():
    c, ch = _closing(armed_by_us=True)
    assert c.step(2.0, _st("OFFBOARD", armed=True, landed=AIR), True, True, ch, in_disarm=False) == [
        EnterFailsafe("controller stopped (SIGTERM) during ARM; PX4 accepted the arm command, in the air")]
    assert not c.active


def test_closing_notes_the_first_answer_to_the_arm_command_only():
    c, _ = _closing()
    c.arm_answered(False, VehicleCommandResult(command="arm", ok=False, result=1))
    c.arm_answered(True, VehicleCommandResult(command="arm", ok=True))
    assert c.note == "PX4 refused the arm command in flight"
    assert c.final_reason("gave up", False) == ("controller stopped (SIGTERM) during ARM; PX4 refused the arm command "
                                                "in flight; gave up")
    idle = Closing(arm_answer_wait_s=4.0)
    idle.arm_answered(True, None)  # not closing: nothing to note
    assert idle.note == "" and not idle.active
    c, _ = _closing()
    c.arm_answered(False, None)
    assert c.note == "the arm command in flight got no answer"


def test_stop_with_an_arm_in_flight_streams_landed_thrust_so_that_px4_accepts_the_disarm():
    # a user's idle thrust above 0.09 would keep PX4's land detector from concluding: once stopping,
    # the stream goes to landed_thrust, and the disarm of the arm that PX4 accepted meanwhile is taken
    px4 = make(replies={"arm": [Reply(ok=True, delay_s=1.0)]}, px4={"auto_disarm_s": None}, idle_thrust=0.2)
    stopped: list[float] = []

    def stop(p: ScriptedPX4) -> None:
        stopped.append(p.t)
        p._take(p.seq.stop(p.t, "SIGTERM"))

    px4.hooks.append((lambda p: any(c[1] == "arm" for c in p.commands), stop))
    px4.run(20.0)
    assert px4.seq.phase is Phase.ABORTED
    assert px4.seq.reason.endswith("PX4 accepted the arm command that was in flight: disarmed it again")
    before = [sp.thrust for t, sp in px4.setpoints if t < stopped[0]]
    after = [sp.thrust for t, sp in px4.setpoints if t > stopped[0]]
    assert before and set(before) == {0.2}
    assert after and set(after) == {px4.seq.cfg.landed_thrust}
    assert [c[1] for c in px4.commands] == ["set_mode", "arm", "disarm"]
    assert not any("Disarming denied" in r for r in px4.reasons())
    assert not px4.armed


def test_estimate_stale_in_flight_commands_land_and_stops_setpoints():
    px4 = make(mission=quick_mission(hold_s=30.0))
    timeout = px4.seq.cfg.estimate_timeout_s
    in_flight(px4)
    t_kill = px4.t
    px4.estimator_alive = False
    px4.run(3.0, until=lambda p: False)
    assert px4.seq.phase is Phase.FAILSAFE
    lands = [t for t, c, _ in px4.commands if c == "land"]
    assert len(lands) == 1
    assert timeout <= lands[0] - t_kill <= timeout + 0.04  # stale + one tick
    # after the estimate stopped: only the ride-through's level setpoints at the hover thrust, on
    # the 50 Hz grid, until the LAND command; none after it
    hole = [(t, sp) for t, sp in px4.setpoints if t > t_kill + 0.01]
    assert all(t < lands[0] for t, _ in hole)
    ride = px4.seq.alt.hover_estimate()
    assert len(hole) >= 0.8 * (timeout - px4.seq.cfg.ride_through_after_s) / px4.seq.cfg.idle_period_s
    assert all(abs(sp.q_wxyz[1]) < 1e-9 and abs(sp.q_wxyz[2]) < 1e-9 and abs(sp.thrust - ride) < 0.02
               for _, sp in hole), hole[:3]
    assert px4.seq.ride_throughs == 1
    assert px4_landing_seen(px4) is not None and px4.nav == "AUTO_LAND"
    px4.run(90.0)
    assert px4.seq.done and not px4.seq.success and px4.seq.phase is Phase.FAILSAFE
    assert px4.seq.reason.startswith(f"estimate stale: last one {round(timeout * 100)}")
    assert "PX4 accepted LAND and lands by itself (mode AUTO_LAND)" in px4.seq.reason
    # nothing more: no re-arm, no OFFBOARD
    px4.run(20.0, until=lambda p: False)
    assert [c[1] for c in px4.commands].count("land") == 1
    assert [c[1] for c in px4.commands].count("set_mode") == 1
    assert [c[1] for c in px4.commands].count("arm") == 1


def test_a_one_and_a_half_second_hole_in_the_estimates_ends_in_failsafe_land():
    px4 = make(mission=quick_mission(hold_s=30.0))
    in_flight(px4)
    t_kill = px4.t
    px4.estimator_alive = False
    px4.run(1.5, until=lambda p: False)
    px4.estimator_alive = True  # too late: PX4 lands
    px4.run(90.0)
    assert px4.seq.phase is Phase.FAILSAFE and px4.seq.done and not px4.seq.success
    assert px4.seq.reason.startswith("estimate stale: last one 6")
    assert "PX4 accepted LAND and lands by itself (mode AUTO_LAND)" in px4.seq.reason
    assert [c[1] for c in px4.commands].count("land") == 1
    assert px4.nav == "AUTO_LAND"
    land_t = next(t for t, c, _ in px4.commands if c == "land")
    assert all(t < land_t for t, _ in px4.setpoints if t > t_kill)  # nothing after the LAND, even once it came back


def test_failsafe_watches_px4_land_until_it_disarms_commanding_nothing():
    px4 = make(mission=quick_mission(hold_s=30.0))
    in_flight(px4)
    px4.estimator_alive = False
    px4.run(90.0)
    assert px4.seq.done and not px4.seq.success and px4.seq.phase is Phase.FAILSAFE
    assert px4.seq.reason.endswith("; PX4 accepted LAND and lands by itself (mode AUTO_LAND); landed and disarmed")
    assert px4.z == 0.0 and not px4.armed  # PX4 landed and disarmed by itself (auto-disarm)
    t_seen = px4_landing_seen(px4)
    assert any(r.endswith("; watching until it disarms") for r in px4.reasons())
    assert all(t <= t_seen for t, _c, _m in px4.commands) and all(t <= t_seen for t, _ in px4.setpoints)


def test_failsafe_watch_is_bounded_when_px4_never_disarms():
    px4 = make(mission=quick_mission(hold_s=30.0), px4={"auto_disarm_s": None}, failsafe_watch_s=5.0)
    in_flight(px4)
    px4.estimator_alive = False
    px4.run(90.0)
    assert px4.seq.done and not px4.seq.success
    assert px4.seq.reason.endswith("PX4 accepted LAND and lands by itself (mode AUTO_LAND); still armed after 5 s")
    assert px4.armed and px4.z == 0.0  # on the ground, PX4's business now
    t_done = px4.seq.timeline[-1][0]
    assert 5.0 < t_done - px4_landing_seen(px4) <= 5.0 + 0.05


def test_unhealthy_estimate_in_flight_commands_land():
    px4 = make(mission=quick_mission(hold_s=30.0))
    in_flight(px4)
    px4.estimate_healthy = False
    px4.run(1.0, until=lambda p: False)
    assert px4.seq.phase is Phase.FAILSAFE
    assert px4.seq.reason.startswith("estimator unhealthy: alt timeout while armed")
    assert [c[1] for c in px4.commands][-1] == "land"


def test_land_refused_in_failsafe_is_retried():
    px4 = make(mission=quick_mission(hold_s=30.0), replies={"land": [Reply(ok=False, result=4, texts=["busy"]),
                                                                      Reply(ok=True)]})
    in_flight(px4)
    px4.estimator_alive = False
    px4.run(5.0, until=lambda p: False)
    assert [c[1] for c in px4.commands].count("land") == 2
    px4.run(20.0, until=lambda p: p.seq.done)  # PX4 lands it from the take-off climb
    assert px4.seq.done and "PX4 accepted LAND" in px4.seq.reason


def test_link_lost_in_flight_is_a_failsafe():
    px4 = make(mission=quick_mission(hold_s=30.0), status_timeout_s=1.0)
    in_flight(px4)
    px4.status_enabled = False
    px4.run(2.0, until=lambda p: p.seq.phase is Phase.FAILSAFE)
    assert px4.seq.reason.startswith("link lost while armed (no vehicle status from the bridge for 1.")


def test_stop_while_flying_lands():
    px4 = make(mission=quick_mission(hold_s=30.0))
    in_flight(px4)
    actions = px4.seq.stop(px4.t, "SIGTERM")
    cmds = [a.request.command for a in actions if isinstance(a, SendCommand)]
    assert cmds == ["land"]
    assert px4.seq.phase is Phase.FAILSAFE
    assert "controller stopping (SIGTERM) while armed" in px4.seq.reason


def test_a_stopping_controller_is_done_once_px4_is_seen_landing():
    # PX4 seen landing is the end of a stopping controller's work: it lands by itself, and the
    # controller does not hold its launcher for the failsafe's watch (stopping within a second)
    px4 = make(mission=quick_mission(hold_s=30.0))
    in_flight(px4)
    t_stop = px4.t
    stop_when(px4, lambda p: True)
    px4.run(5.0, until=lambda p: p.seq.done)
    assert px4.seq.done and px4.nav == "AUTO_LAND" and px4.t - t_stop < 1.0, (px4.t - t_stop, px4.seq.reason)
    assert px4.seq.reason.endswith("PX4 accepted LAND and lands by itself (mode AUTO_LAND)"), px4.seq.reason


def test_a_failsafe_without_a_stop_watches_px4_land_to_the_end():
    px4 = make(mission=quick_mission(hold_s=30.0))
    in_flight(px4)
    px4.estimator_alive = False
    px4.run(90.0)
    assert px4.seq.done and px4.seq.reason.endswith("landed and disarmed"), px4.seq.reason


def test_stop_before_arming_just_aborts():
    px4 = make()
    px4.run(20.0, until=lambda p: p.seq.phase is Phase.STREAM)
    actions = px4.seq.stop(px4.t, "SIGTERM")
    assert not [a for a in actions if isinstance(a, SendCommand)]
    assert px4.seq.phase is Phase.ABORTED and "was not armed" in px4.seq.reason


def test_failsafe_never_overrides_the_pilot():
    refusal = Reply(ok=False, result=1, texts=["Command denied: busy"])
    px4 = make(mission=quick_mission(hold_s=30.0), replies={"land": [refusal] * 8})
    in_flight(px4)
    px4.estimator_alive = False
    px4.run(3.0, until=lambda p: p.seq.retry == 1)
    assert px4.seq.phase is Phase.FAILSAFE and [c[1] for c in px4.commands].count("land") == 1
    px4.nav = px4.hb_nav = "POSCTL"  # the pilot takes over (shows in the next status)
    px4.run(3.0, until=lambda p: p.seq.done)
    assert px4.seq.done and not px4.seq.success
    assert px4.seq.reason.endswith("; PX4/pilot has control (mode POSCTL): stopped commanding")
    px4.run(10.0, until=lambda p: False)
    assert [c[1] for c in px4.commands].count("land") == 1  # no LAND after the pilot took over
    assert px4.nav == "POSCTL"


def test_failsafe_land_accepted_is_confirmed_in_the_status_and_retried_if_not():
    px4 = make(mission=quick_mission(hold_s=30.0), px4={"auto_disarm_s": None},
               replies={"land": [Reply(ok=True, apply=False), Reply(ok=True)]})
    in_flight(px4)
    px4.estimator_alive = False
    px4.run(1.5, until=lambda p: False)
    assert [c[1] for c in px4.commands].count("land") == 1
    assert px4.seq.phase is Phase.FAILSAFE and not px4.seq.done  # the ack alone does not finish it
    px4.run(90.0)
    assert px4.seq.done
    assert "PX4 accepted LAND but the status still shows OFFBOARD after 2.5 s; retry 1/8 in 0.5 s" in px4.reasons()
    assert [c[1] for c in px4.commands].count("land") == 2
    assert "; PX4 accepted LAND and lands by itself (mode AUTO_LAND)" in px4.seq.reason
    t_seen = px4_landing_seen(px4)
    t_hb = min(h for h in px4.heartbeats if h >= max(t for t, c, _ in px4.commands if c == "land"))
    assert t_seen >= t_hb  # only once a heartbeat (the status) showed AUTO_LAND


def test_stop_with_an_arm_command_in_flight_waits_for_it_and_disarms_if_accepted():
    px4 = make(replies={"arm": [Reply(ok=True, delay_s=1.0)]}, px4={"auto_disarm_s": None})
    stop_when(px4, lambda p: any(c[1] == "arm" for c in p.commands))
    px4.run(20.0)
    assert px4.seq.done and not px4.seq.success
    assert px4.seq.phase is Phase.ABORTED
    assert px4.seq.reason == ("controller stopped (SIGTERM) during ARM; PX4 accepted the arm command that was in "
                              "flight: disarmed it again")
    assert any(r.startswith("controller stopped (SIGTERM) during ARM: waiting up to 4 s for the answer to the arm "
                            "command in flight") for r in px4.reasons())
    assert [c[1] for c in px4.commands] == ["set_mode", "arm", "disarm"]
    px4.run(3.0, until=lambda p: False)
    assert not px4.armed  # nobody left an armed vehicle behind


def test_stop_with_an_arm_command_in_flight_that_is_refused_just_aborts():
    px4 = make(replies={"arm": [Reply(ok=False, result=1, texts=["Arming denied: busy"], delay_s=1.0)]})
    stop_when(px4, lambda p: any(c[1] == "arm" for c in p.commands))
    px4.run(20.0)
    assert px4.seq.phase is Phase.ABORTED
    assert px4.seq.reason == "controller stopped (SIGTERM) during ARM; PX4 refused the arm command in flight"
    assert [c[1] for c in px4.commands] == ["set_mode", "arm"]  # no retry, no disarm
    assert not px4.armed


def test_abort_with_an_arm_command_in_flight_disarms_if_px4_armed():
    # PX4 leaves OFFBOARD while the arm request is in flight (max_retries 0: that aborts), then
    # accepts the arm: the vehicle would sit armed in Hold with nobody in control
    px4 = make(replies={"arm": [Reply(ok=True, delay_s=1.0)]}, px4={"auto_disarm_s": None}, max_retries=0)

    def leave(p: ScriptedPX4) -> None:
        p.nav = p.hb_nav = "AUTO_LOITER"

    px4.hooks.append((lambda p: any(c[1] == "arm" for c in p.commands), leave))
    px4.run(20.0)
    assert px4.seq.phase is Phase.ABORTED
    assert px4.seq.reason == ("PX4 keeps leaving OFFBOARD before arming (now AUTO_LOITER); PX4 accepted the arm "
                              "command that was in flight: disarmed it again")
    assert [c[1] for c in px4.commands] == ["set_mode", "arm", "disarm"]
    px4.run(3.0, until=lambda p: False)
    assert not px4.armed


def test_stop_after_arming_before_the_mission_disarms_instead_of_landing():
    px4 = make(px4={"auto_disarm_s": None})
    stop_when(px4, lambda p: p.seq.armed_by_us and p.seq.phase is Phase.ARM)
    px4.run(20.0)
    assert px4.seq.phase is Phase.ABORTED
    assert px4.seq.reason == "controller stopped (SIGTERM) during ARM; PX4 accepted the arm command: disarmed it again"
    assert [c[1] for c in px4.commands] == ["set_mode", "arm", "disarm"]
    assert not px4.armed


def test_stop_in_failsafe_between_land_retries_still_retries_land():
    busy = Reply(ok=False, result=1, texts=["Command denied: busy"])
    px4 = make(mission=quick_mission(hold_s=30.0), replies={"land": [busy, busy, Reply(ok=True)]})
    in_flight(px4)
    px4.estimator_alive = False
    stop_when(px4, lambda p: p.seq.retry == 1)  # SIGTERM while waiting for the first retry
    px4.run(90.0)
    assert [c[1] for c in px4.commands].count("land") == 3
    assert "PX4 accepted LAND and lands by itself (mode AUTO_LAND)" in px4.seq.reason


def test_stop_after_touchdown_finishes_disarming():
    px4 = make(px4={"land_detect_s": 1.5, "auto_disarm_s": None})
    stop_when(px4, lambda p: p.seq.phase is Phase.DISARM)
    px4.run(80.0)
    assert px4.seq.phase is Phase.DONE and px4.seq.success
    assert [c[1] for c in px4.commands] == ["set_mode", "arm", "disarm"]  # no LAND on the ground
    assert not px4.armed


def test_expire_finishes_with_what_was_left_undone():
    px4 = make(mission=quick_mission(hold_s=30.0), replies={"land": [Reply(ok=True, delay_s=1e9)]})
    in_flight(px4)
    px4._take(px4.seq.stop(px4.t, "SIGTERM"))
    px4.run(1.0, until=lambda p: False)
    assert not px4.seq.done
    px4.seq.expire(px4.t, "the controller exits 8 s after the stop request")
    assert px4.seq.done and not px4.seq.success
    assert px4.seq.reason.endswith("; unfinished: the controller exits 8 s after the stop request")


# --- a vehicle outside the envelope (EnvelopeWatch) ---------------------------------------------


def _law(thrust: float = 0.8, saturated: int = 1, vz_sp: float = -2.0):
    from services.controller.altitude import AltitudeOutput

    return AltitudeOutput(thrust=thrust, vz_sp_ned_m_s=vz_sp, u=0.0, hover_thrust=0.5, tilt_factor=1.0,
                          saturated=saturated)


def test_envelope_watch_lands_a_vehicle_whose_collective_stays_at_its_maximum_while_climbing():
    from services.controller.closing import EnvelopeWatch

    w = EnvelopeWatch(min_thrust_to_weight=1.2, saturation_s=5.0)
    assert w.step(0.0, None, _law()) is None
    assert w.step(4.9, None, _law()) is None
    assert w.step(2.0, None, _law(saturated=0)) is None  # a moment below the maximum starts it over
    for t in (2.1, 4.0, 6.0):
        assert w.step(t, None, _law()) is None
    fx = w.step(7.2, None, _law())
    assert isinstance(fx, EnterFailsafe)
    assert fx.reason == ("vehicle outside the flight envelope: collective at its maximum 0.80 for 5.1 s while "
                         "climbing (too heavy or too weak for it)")
    assert "\n" not in fx.reason
    assert w.step(7.3, None, _law()) is None  # said once


def test_envelope_watch_ignores_saturation_in_a_descent_and_holding_counts():
    from services.controller.closing import EnvelopeWatch

    w = EnvelopeWatch(min_thrust_to_weight=1.2, saturation_s=5.0)
    for t in range(0, 20):
        assert w.step(float(t), None, _law(vz_sp=0.7)) is None  # descending: not the vehicle's weakness
    for t in range(20, 26):
        fx = w.step(float(t), None, _law(vz_sp=0.0))
    assert fx is not None and "while holding" in fx.reason


def test_envelope_watch_takes_the_identified_thrust_to_weight_once_converged():
    from schemas.messages import VehicleIdentity
    from services.controller.closing import EnvelopeWatch

    w = EnvelopeWatch(min_thrust_to_weight=1.2, saturation_s=5.0)
    weak = VehicleIdentity(hover_thrust=0.87, thrust_gain_m_s2=11.3, thrust_to_weight=1.15, converged=False)
    assert w.step(0.0, weak, _law(saturated=0)) is None  # not converged: not yet a verdict
    assert w.step(0.1, VehicleIdentity(), _law(saturated=0)) is None  # NaN: nothing known
    fine = VehicleIdentity(hover_thrust=0.49, thrust_gain_m_s2=20.0, thrust_to_weight=2.04, converged=True)
    assert w.step(0.2, fine, _law(saturated=0)) is None
    weak = VehicleIdentity(hover_thrust=0.87, thrust_gain_m_s2=11.3, thrust_to_weight=1.15, converged=True)
    fx = w.step(0.3, weak, _law(saturated=0))
    assert fx == EnterFailsafe("vehicle outside the flight envelope: thrust-to-weight 1.15 identified (hover "
                               "thrust 0.87), below 1.2")


def test_a_vehicle_too_heavy_for_its_motors_is_landed_not_flown_away():
    """The batch sim with a vehicle our collective cannot lift (2 kg on 4 x 5.4 N: thrust-to-weight
    1.1, hover thrust 0.91 above the law's 0.8): the take-off saturates the collective, the watch
    says why in one line, PX4 lands it (it never left the ground) and disarms; the vehicle never
    climbed."""
    from harness.simflight import BatchFlight, wait_boot
    from services.controller.mission import mission_from_dict
    from services.controller.sequencer_config import SequencerConfig
    from services.sim.params import SimParams

    mission = mission_from_dict({"name": "heavy", "steps": [{"takeoff": 3.0}, {"hold": 5.0}, {"land": True}]})
    cfg = SequencerConfig()
    f = BatchFlight(mission, cfg, seed=3, sim_kwargs={"params": SimParams(mass_kg=2.0, max_thrust_n=5.4)})
    seq = f.seq
    wait_boot(f, 6.0)
    assert f.fly(timeout_s=90.0)
    reasons = [r for _, _, r in seq.timeline]
    said = [r for r in reasons if "outside the flight envelope" in r]
    assert said and "collective at its maximum 0.80" in said[0]
    assert seq.phase is Phase.FAILSAFE and not seq.success
    assert max(-t.z for t in f.log.truth) < 0.5  # never a fly-away: it did not get up
    assert not f.sim.autopilot.armed and f.log.truth[-1].on_ground
