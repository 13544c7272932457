"""The sequencer's phase table against the scripted PX4 (``sequencer_rig.py``; pure: events in,
actions out, no clock): the phases in order, the stream, arming, the mission's steps, the landing
and the disarm, what the vehicle does by itself, commands refused and retried, the bridge's view of
our setpoints, the settings' checks.

Its parts have their own tests: test_inputs.py (what came in, how fresh), test_pacing.py (when
setpoints and statuses go out), test_pilot.py (who flies), test_closing.py (failsafe, stopping,
aborting with an arm command in flight), test_readiness.py (PX4 ready for the stream).
"""

from __future__ import annotations

import itertools
import math

import pytest

from harness.vehicle_model import LAND_THRUST_MAX
from services.controller.altitude import AltitudeGains
from services.controller.mission import simple_mission
from services.controller.sequencer import Phase
from services.controller.sequencer_config import SequencerConfig
from tests.unit.controller.sequencer_rig import (
    Reply,
    ScriptedPX4,
    ground_contact_and_landed_times,
    in_flight,
    make,
    quick_mission,
)


def test_happy_path_visits_every_phase_in_order_and_lands():
    px4 = make()
    px4.run(80.0)
    assert px4.seq.done and px4.seq.success, px4.reasons()
    assert px4.phase_path() == [Phase.WAIT_LINK, Phase.WAIT_ESTIMATE, Phase.STREAM, Phase.REQUEST_OFFBOARD, Phase.ARM,
                          Phase.MISSION, Phase.LAND, Phase.DISARM, Phase.DONE]
    assert [c[1] for c in px4.commands] == ["set_mode", "arm", "disarm"]
    assert px4.commands[0][2] == "OFFBOARD"
    res = px4.seq.result()
    assert res.success and res.phase == "DONE" and res.steps_completed == res.steps_total
    assert "complete" in res.reason
    assert px4.z == 0.0 and not px4.armed


def test_take_off_waits_for_the_altimeter_to_settle_after_a_barometer_recalibration():
    # PX4 recalibrates its barometer (the estimator counts an altimeter reset) just as the vehicle
    # arms: the take-off waits alt_settle_s, idling armed on the ground, then the mission flies
    # (5 Hz heartbeats: PX4's confirmation of the arming does not hide the wait)
    px4 = make(px4={"heartbeat_s": 0.2})
    bumped = {}

    def recalibrate(p):
        p.alt_resets += 1
        bumped["t"] = p.t

    px4.hooks.append((lambda p: p.seq.phase is Phase.ARM and p.armed, recalibrate))  # just accepted
    px4.run(80.0)
    assert px4.seq.done and px4.seq.success, px4.reasons()
    takeoff = px4.phase_entries(Phase.MISSION)[0]
    settle = px4.seq.cfg.alt_settle_s
    assert bumped["t"] + settle <= takeoff <= bumped["t"] + settle + 0.1, (bumped, takeoff)
    assert any("once the altimeter has settled" in r for r in px4.reasons()), px4.reasons()
    # idle while waiting: no setpoint above the idle thrust before the take-off
    assert max(a.thrust for t, a in px4.setpoints if t < takeoff) <= px4.seq.cfg.idle_thrust
    # without a reset the take-off follows the arming at once
    plain = make(px4={"heartbeat_s": 0.2})
    plain.run(80.0)
    assert plain.phase_entries(Phase.MISSION)[0] - plain.phase_entries(Phase.ARM)[0] < 0.5


def test_px4_disarming_by_itself_after_touchdown_completes_the_landing():
    # our disarm request gets no answer (the bridge's query is lost), but PX4's auto-disarm
    # (COM_DISARM_LAND, 2 s after its land detector concluded) disarms the vehicle: the status
    # shows it disarmed on the ground and the landing is complete without a disarm answer
    px4 = make(replies={"disarm": [Reply(ok=True, delay_s=1e9)]}, px4={"land_detect_s": 1.0, "auto_disarm_s": 2.0})
    px4.run(80.0)
    assert px4.seq.success, px4.reasons()
    assert px4.seq.phase is Phase.DONE and not px4.armed
    assert [c[1] for c in px4.commands] == ["set_mode", "arm", "disarm"]
    assert px4.pending  # the disarm was never answered
    assert px4.seq.reason.endswith("complete: landed and disarmed")


@pytest.mark.parametrize("cfg", [{}, {"stream_s": 1.0, "min_stream_setpoints": 20}], ids=["defaults", "1s-20"])
def test_offboard_requested_only_after_streaming_for_the_configured_time(cfg):
    px4 = make(**cfg)
    c = px4.seq.cfg
    px4.run(20.0, until=lambda p: any(c[1] == "set_mode" for c in p.commands))
    t_mode = px4.commands[0][0]
    before = [t for t, _ in px4.setpoints if t <= t_mode]
    assert len(before) >= c.min_stream_setpoints
    assert t_mode - before[0] >= c.stream_s - 1e-9
    # all of those were idle: level, idle thrust (low enough for PX4's land detector to keep the
    # vehicle landed once armed), and they kept coming at >= 50 Hz
    assert c.idle_thrust <= LAND_THRUST_MAX
    assert all(sp.thrust == pytest.approx(c.idle_thrust) and sp.q_wxyz == pytest.approx((1, 0, 0, 0))
               for t, sp in px4.setpoints)
    gaps = [b - a for a, b in itertools.pairwise(before)]
    assert max(gaps) <= 0.02 + 1e-6


def test_arming_is_sent_only_after_offboard_shows_in_the_status():
    px4 = make()
    px4.run(20.0, until=lambda p: any(c[1] == "arm" for c in p.commands))
    t_arm = next(t for t, c, _ in px4.commands if c == "arm")
    # the heartbeat that showed OFFBOARD came before the arm request
    offboard_seen = [t for t, st in px4.statuses if st.nav_state_name == "OFFBOARD"]
    assert offboard_seen and offboard_seen[0] <= t_arm


def test_ground_contact_cuts_the_thrust_so_that_px4_says_landed_then_one_disarm():
    # PX4's land detector needs 1 s on the ground at thrust <= 0.09: with the descent thrust still
    # on it never concludes (and refuses to disarm). The controller detects the contact itself (no
    # vertical motion although the thrust is well below hover), ramps the thrust down to 0, and
    # disarms once PX4 says landed: once, never refused.
    px4 = make(px4={"land_detect_s": 1.0, "auto_disarm_s": None})
    seen = ground_contact_and_landed_times(px4)
    px4.run(80.0)
    cfg = px4.seq.cfg
    assert px4.seq.success, px4.reasons()
    t_cut, reason = next((t, r) for t, p, r in px4.seq.timeline if p == "DISARM")
    assert reason.startswith(f"touchdown (no vertical motion for {cfg.still_s:g} s at thrust 0.")
    assert reason.endswith("); thrust down to 0 for PX4's land detector, then disarming")
    assert seen["contact"] + cfg.still_s <= t_cut < seen["landed"]
    assert seen["phase_at_landed"] is Phase.DISARM  # the cascade's descent thrust never let PX4 conclude
    # the thrust ramps down from the cascade's over thrust_cut_s, then stays at landed_thrust
    cut = [(t, sp.thrust) for (t, sp), ph in zip(px4.setpoints, px4.setpoint_phases, strict=True)
           if ph is Phase.DISARM]
    thrusts = [th for _, th in cut]
    assert thrusts[0] > 0.2 and thrusts == sorted(thrusts, reverse=True)
    assert all(th == cfg.landed_thrust for t, th in cut if t >= t_cut + cfg.thrust_cut_s)
    t_low = next(t for t, th in cut if th <= LAND_THRUST_MAX)
    assert t_low <= t_cut + cfg.thrust_cut_s
    assert seen["landed"] >= t_low + 1.0  # PX4 concluded only on the low thrust
    disarms = [t for t, c, _ in px4.commands if c == "disarm"]
    assert len(disarms) == 1 and disarms[0] >= seen["landed"]
    assert any(f"waiting up to {cfg.land_detect_wait_s:g} s for PX4's land detector" in r for r in px4.reasons())
    assert not any("Disarming denied" in r for r in px4.reasons())
    res = px4.seq.result()
    assert res.touchdown_vz_m_s is not None and 0.1 < res.touchdown_vz_m_s < 0.6  # the slow final descent


def test_a_false_contact_in_the_air_goes_back_to_land_and_still_lands():
    # the estimate shows the vehicle stopped at 1 m (an estimator error) while it still descends:
    # the controller takes that for ground contact and cuts the thrust; the estimate comes back
    # right after, showing the vehicle falling: it flies the descent again and lands
    px4 = make(px4={"land_detect_s": 0.5, "auto_disarm_s": None})
    frozen: dict = {}

    def stuck(p: ScriptedPX4):
        if p.seq.phase is Phase.LAND and -p.z < 1.0 and "until" not in frozen:
            frozen.setdefault("z", p.z)
        if "z" in frozen and "until" not in frozen and p.seq.phase is Phase.DISARM:
            frozen["cut_z"] = p.z
            frozen["until"] = p.t + 0.1  # the estimator recovers 0.1 s after the cut
        if "z" in frozen and p.t < frozen.get("until", math.inf):
            return frozen["z"], 0.0
        return None

    px4.estimate_override = stuck
    px4.run(80.0)
    assert px4.seq.success, px4.reasons()
    assert px4.phase_path()[-6:] == [Phase.MISSION, Phase.LAND, Phase.DISARM, Phase.LAND, Phase.DISARM, Phase.DONE]
    assert frozen["cut_z"] < -0.5  # the first cut happened in the air
    back = [r for r in px4.reasons() if "that was no touchdown" in r]
    assert len(back) == 1 and back[0].endswith("after the thrust cut: that was no touchdown; landing again under "
                                                "control")
    t_back, t_second = px4.phase_entries(Phase.LAND)[1], px4.phase_entries(Phase.DISARM)[1]
    flown = [sp.thrust for t, sp in px4.setpoints if t_back <= t < t_second]
    assert max(flown) > 0.4  # the cascade caught the fall
    assert px4.z == 0.0 and not px4.armed
    assert [c[1] for c in px4.commands].count("disarm") == 1
    assert not any("Disarming denied" in r for r in px4.reasons())


def test_px4_never_saying_landed_gets_a_bounded_number_of_disarm_attempts():
    # PX4's land detector never concludes: after land_detect_wait_s the controller tries to
    # disarm anyway, PX4 refuses each time, and after max_retries it gives up (still at the cut thrust)
    px4 = make(px4={"land_detect_s": 1e9, "auto_disarm_s": None}, max_retries=3)
    px4.run(80.0)
    cfg = px4.seq.cfg
    assert px4.seq.done and not px4.seq.success
    assert px4.seq.phase is Phase.ABORTED
    assert px4.seq.reason == ("gave up disarming after 3 retries: PX4 refused disarming: Disarming denied: "
                              "not landed")
    t_cut = px4.phase_entries(Phase.DISARM)[0]
    disarms = [t for t, c, _ in px4.commands if c == "disarm"]
    assert len(disarms) == cfg.max_retries + 1
    assert disarms[0] >= t_cut + cfg.land_detect_wait_s
    gaps = [round(b - a, 2) for a, b in itertools.pairwise(disarms)]
    assert gaps == pytest.approx([0.5 + 0.05, 1.0 + 0.05, 2.0 + 0.05], abs=0.03)  # backoff + PX4's answer
    assert any(f"waiting up to {cfg.land_detect_wait_s:g} s for PX4's land detector" in r for r in px4.reasons())
    # meanwhile nothing lifted the vehicle: the thrust stayed cut
    assert all(sp.thrust <= LAND_THRUST_MAX for (t, sp) in px4.setpoints if t >= t_cut + cfg.thrust_cut_s)
    assert px4.z == 0.0


def test_disarm_refused_while_px4_thinks_it_flies_is_retried():
    # PX4's land detector needs 4 s; the controller waits only 1 s, then disarms: refused until PX4
    # concludes, retried with backoff, the thrust kept cut meanwhile
    px4 = make(px4={"land_detect_s": 4.0, "auto_disarm_s": None}, land_detect_wait_s=1.0)
    seen = ground_contact_and_landed_times(px4)
    px4.run(80.0)
    assert px4.seq.success, px4.reasons()
    assert any(r.startswith("PX4 refused disarming: Disarming denied: not landed; retry 1/8") for r in px4.reasons())
    disarms = [t for t, c, _ in px4.commands if c == "disarm"]
    assert len(disarms) >= 2
    assert all(t < seen["landed"] for t in disarms[:-1]) and disarms[-1] >= seen["landed"]
    t_cut = px4.phase_entries(Phase.DISARM)[0]
    assert all(sp.thrust <= LAND_THRUST_MAX for (t, sp) in px4.setpoints if t >= t_cut + px4.seq.cfg.thrust_cut_s)


def test_px4_reporting_landed_during_the_descent_is_a_touchdown_too():
    # a cascade allowed down to 0.05 thrust: on the ground its thrust sinks below 0.09 and PX4's
    # land detector concludes before the contact detection (made slow here) does
    px4 = make(px4={"land_detect_s": 0.5, "auto_disarm_s": None}, gains=AltitudeGains(thrust_min=0.05), still_s=30.0)
    px4.run(120.0)
    assert px4.seq.success, px4.reasons()
    reason = next(r for t, p, r in px4.seq.timeline if p == "DISARM")
    assert reason.startswith("touchdown (PX4 reports landed); thrust down to 0")
    assert [c[1] for c in px4.commands].count("disarm") == 1


def test_defaults_fit_what_px4_needs():
    c = SequencerConfig()
    assert c.idle_thrust <= LAND_THRUST_MAX and c.landed_thrust <= LAND_THRUST_MAX  # the land detector
    # above PX4 SITL's longest stream hole (0.23 s), below PX4's own offboard loss timeout (1 s)
    assert 0.23 < c.estimate_timeout_s < 1.0
    assert c.heartbeat_lead_s == 0.0  # the bridge asks PX4 for the confirming heartbeat itself
    # PX4 arms in OFFBOARD with no stream lead at all: a short one, of a few setpoints
    assert c.stream_s <= 0.5 and c.min_stream_setpoints * c.idle_period_s <= c.stream_s + 1e-9


@pytest.mark.parametrize(("kw", "needle"), [
    ({"landed_thrust": 0.1}, "landed_thrust 0.1 must be within [0, 0.09]"),
    ({"landed_thrust": -0.01}, "landed_thrust"),
    ({"contact_thrust_margin": 0.5}, "contact_thrust_margin must be within [0, 0.3]"),
    ({"contact_thrust_margin": float("nan")}, "contact_thrust_margin"),
    ({"thrust_cut_s": 0.0}, "thrust_cut_s must be > 0"),
    ({"fall_vz_m_s": -1.0}, "fall_vz_m_s must be > 0"),
    ({"still_s": float("inf")}, "still_s must be > 0"),
    ({"estimate_timeout_s": 0.0}, "estimate_timeout_s must be > 0"),
    ({"idle_thrust": 0.5}, "idle_thrust 0.5 must be within [0, 0.3]"),
])
def test_bad_landing_settings_are_clear_errors(kw, needle):
    with pytest.raises(ValueError) as e:
        SequencerConfig(**kw).validate()
    assert needle in str(e.value)


def test_mission_steps_are_flown_and_reported():
    px4 = make(mission=simple_mission(takeoff_m=2.0, hold_s=1.0, steps_m=[4.0], step_hold_s=1.0))
    max_alt = [0.0]
    px4.hooks.append((lambda p: (max_alt.__setitem__(0, max(max_alt[0], -p.z)) and False), lambda p: None))
    px4.run(80.0)
    assert px4.seq.success
    assert max_alt[0] == pytest.approx(4.0, abs=0.15)
    names = {st.mission_step_name for _, st in px4.statuses}
    assert {"takeoff 2 m", "hold 1 s", "altitude 4 m", "land"} <= names


def test_the_first_status_of_a_step_carries_that_steps_setpoint():
    px4 = make(mission=simple_mission(takeoff_m=2.0, hold_s=1.0, steps_m=[4.0], step_hold_s=1.0))
    px4.run(80.0)
    assert px4.seq.success
    first: dict[str, object] = {}
    for _, st in px4.statuses:
        first.setdefault(st.mission_step_name, st)
    # the vehicle took off from z = 0 (NED): 2 m up is z = -2, 4 m up z = -4
    assert first["takeoff 2 m"].z_setpoint_ned_m == pytest.approx(-2.0)
    assert first["hold 1 s"].z_setpoint_ned_m == pytest.approx(-2.0)
    assert first["altitude 4 m"].z_setpoint_ned_m == pytest.approx(-4.0)
    assert math.isnan(first["land"].z_setpoint_ned_m)


def test_arming_refusal_is_explained_and_retried_with_backoff():
    heading = "Preflight Fail: heading estimate not stable"
    px4 = make(replies={"arm": [Reply(ok=False, result=1, texts=[heading]),
                                Reply(ok=False, result=1, texts=[heading]),
                                Reply(ok=True)]}, max_retries=5, backoff_s=0.5)
    px4.run(80.0)
    reasons = px4.reasons()
    assert f"PX4 refused arming: {heading}; retry 1/5 in 0.5 s" in reasons
    assert f"PX4 refused arming: {heading}; retry 2/5 in 1 s" in reasons
    arms = [t for t, c, _ in px4.commands if c == "arm"]
    assert len(arms) == 3
    assert arms[1] - arms[0] == pytest.approx(0.5 + 0.05, abs=0.03)
    assert arms[2] - arms[1] == pytest.approx(1.0 + 0.05, abs=0.03)
    assert px4.seq.success
    # the retry shows in the published status
    assert any(st.retry == 2 and "heading" in st.reason for _, st in px4.statuses)


def test_refusal_without_reason_text_names_the_result_and_the_gcs_hint():
    px4 = make(replies={"arm": [Reply(ok=False, result=1)]})
    px4.run(30.0, until=lambda p: p.seq.retry == 1)
    assert "PX4 refused arming: TEMPORARILY_REJECTED" in px4.seq.reason
    assert "GCS" in px4.seq.reason


def test_statustext_received_meanwhile_counts_as_the_reason():
    # the reply carries no texts, but a STATUSTEXT arrived while the command was in flight
    px4 = make(replies={"set_mode": [Reply(ok=False, result=2, delay_s=0.2)]})
    px4.hooks.append((lambda p: any(c[1] == "set_mode" for c in p.commands),
                      lambda p: p._take(p.seq.on_text("Switching to Offboard is currently not available", p.t))))
    px4.run(30.0, until=lambda p: p.seq.retry == 1)
    assert px4.seq.reason.startswith("PX4 refused switching to OFFBOARD: Switching to Offboard is currently "
                                     "not available; retry 1/")


def test_retries_exhausted_aborts_with_the_last_reason_and_stops_streaming():
    px4 = make(replies={"arm": [Reply(ok=False, result=2, texts=["Arming denied: Resolve system health failures first"])
                                for _ in range(10)]}, max_retries=3)
    px4.run(60.0)
    assert px4.seq.done and not px4.seq.success
    assert px4.seq.phase is Phase.ABORTED
    assert px4.seq.reason == ("gave up arming after 3 retries: PX4 refused arming: Arming denied: Resolve system "
                              "health failures first")
    assert len([c for c in px4.commands if c[1] == "arm"]) == 4
    n = len(px4.setpoints)
    px4.run(2.0, until=lambda p: False)
    assert len(px4.setpoints) == n  # nothing more sent


def test_accepted_but_never_confirmed_mode_is_retried():
    px4 = make(replies={"set_mode": [Reply(ok=True, apply=False), Reply(ok=True)]}, confirm_timeout_s=2.5)
    px4.run(60.0)
    assert any("PX4 accepted OFFBOARD but the status still shows AUTO_LOITER after 2.5 s; retry 1/" in r
               for r in px4.reasons())
    assert len([c for c in px4.commands if c[1] == "set_mode"]) == 2
    assert px4.seq.success


def test_no_answer_from_the_bridge_is_explained():
    px4 = make(replies={"set_mode": [Reply(ok=False, none=True)]})
    px4.run(30.0, until=lambda p: p.seq.retry == 1)
    assert px4.seq.reason.startswith("no answer from the bridge for switching to OFFBOARD: no reply within 5.0 s;")


def test_a_command_whose_answer_never_comes_is_given_up_and_retried():
    px4 = make(replies={"set_mode": [Reply(ok=True, delay_s=1e9)]}, command_timeout_s=1.0, answer_grace_s=1.0)
    px4.run(60.0)
    assert any("no reply from the bridge's command query" in r for r in px4.reasons())
    assert px4.seq.success


def test_backoff_doubles_up_to_the_maximum():
    px4 = make(replies={"arm": [Reply(ok=False, result=1, delay_s=0.0) for _ in range(6)]},
               backoff_s=0.5, backoff_max_s=2.0, max_retries=6)
    px4.run(60.0, until=lambda p: len([c for c in p.commands if c[1] == "arm"]) == 7)
    arms = [t for t, c, _ in px4.commands if c == "arm"]
    gaps = [round(b - a, 2) for a, b in itertools.pairwise(arms)]
    assert gaps == pytest.approx([0.5, 1.0, 2.0, 2.0, 2.0, 2.0], abs=0.03)


def test_waits_for_link_then_for_a_healthy_estimate_and_sends_nothing_meanwhile():
    px4 = make()
    px4.status_enabled = False
    px4.run(3.0, until=lambda p: False)
    assert px4.seq.phase is Phase.WAIT_LINK
    assert px4.seq.reason == "waiting for the bridge's vehicle status"
    px4.status_enabled = True
    px4.link_up = False
    px4.run(1.0, until=lambda p: False)
    assert px4.seq.reason == "the bridge reports the MAVLink link to PX4 down"
    px4.link_up = True
    px4.estimate_healthy = False
    px4.run(1.0, until=lambda p: False)
    assert px4.seq.phase is Phase.WAIT_ESTIMATE
    assert px4.seq.reason == "waiting for the estimate: estimator unhealthy: alt timeout"
    assert px4.setpoints == [] and px4.commands == []
    px4.estimate_healthy = True
    px4.run(60.0)
    assert px4.seq.success


def test_start_timeout_aborts_with_what_was_missing():
    px4 = make(start_timeout_s=5.0)
    px4.estimator_alive = False
    px4.run(10.0)
    assert px4.seq.phase is Phase.ABORTED
    assert px4.seq.reason == "not ready after 5 s: waiting for the estimate: no estimate yet from the estimator"


def test_estimate_lost_before_arming_stops_streaming_and_waits_again():
    px4 = make(stream_s=5.0)  # a long stream: the estimate goes stale while streaming
    px4.run(20.0, until=lambda p: p.seq.phase is Phase.STREAM)
    px4.estimator_alive = False
    px4.run(px4.seq.cfg.estimate_timeout_s + 0.1, until=lambda p: False)
    assert px4.seq.phase is Phase.WAIT_ESTIMATE
    back = [(p, r) for _t, p, r in px4.seq.timeline if r.endswith("; stopped streaming before arming")]
    assert len(back) == 1
    assert back[0][0] == "WAIT_ESTIMATE" and back[0][1].startswith("estimate stale: last one 6")
    assert not [c for c in px4.commands if c[1] in ("set_mode", "arm")]
    n = len(px4.setpoints)
    px4.run(0.5, until=lambda p: False)
    assert len(px4.setpoints) == n
    px4.estimator_alive = True
    px4.run(60.0)
    assert px4.seq.success


def test_already_armed_vehicle_is_not_touched():
    px4 = make()
    px4.armed = px4.hb_armed = True
    px4.run(5.0)
    assert px4.seq.phase is Phase.ABORTED
    assert "already armed" in px4.seq.reason
    assert px4.commands == [] and px4.setpoints == []


def test_vehicle_leaving_offboard_stops_commanding_and_never_reenters():
    px4 = make(mission=quick_mission(hold_s=30.0))
    in_flight(px4)
    n_cmd = len(px4.commands)
    px4.nav = "AUTO_LOITER"  # pilot switched to Hold (or PX4 failsafe)
    px4.failsafe = True
    px4.run(1.5, until=lambda p: p.seq.done)
    assert px4.seq.phase is Phase.ABORTED and not px4.seq.success
    assert px4.seq.reason == ("vehicle left OFFBOARD by itself: now AUTO_LOITER (PX4 failsafe); stopped commanding, "
                              "will not re-enter OFFBOARD or re-arm")
    t_abort = px4.t
    # PX4 lands, disarms; even when it comes back to OFFBOARD and disarmed the controller stays out
    px4.run(30.0, until=lambda p: False)
    px4.nav = px4.hb_nav = "OFFBOARD"
    px4.run(5.0, until=lambda p: False)
    assert len(px4.commands) == n_cmd
    assert all(t <= t_abort for t, _ in px4.setpoints)


def test_disarmed_in_flight_is_reported_and_not_rearmed():
    px4 = make(mission=quick_mission(hold_s=30.0))
    in_flight(px4)
    px4.armed = px4.hb_armed = False
    px4.run(1.0, until=lambda p: p.seq.done)
    assert px4.seq.phase is Phase.ABORTED
    assert px4.seq.reason.startswith("PX4 disarmed the vehicle in flight (mode OFFBOARD)")
    px4.run(5.0, until=lambda p: False)
    assert [c[1] for c in px4.commands].count("arm") == 1


def test_disarmed_high_up_during_the_descent_is_no_landing():
    # PX4's land detector says "landed" whenever the vehicle is disarmed (MulticopterLandDetector::
    # _get_landed_state), so its landed state after a disarm says nothing about where the vehicle is
    px4 = make(mission=quick_mission(takeoff_m=20.0, hold_s=1.0), px4={"auto_disarm_s": None})
    px4.run(80.0, until=lambda p: p.seq.phase is Phase.LAND and -p.z < 15.0)
    px4.set_armed(False)  # the pilot's kill switch, or a PX4 failsafe
    px4.run(3.0, until=lambda p: p.seq.done)
    assert px4.seq.done and -px4.z > 5.0  # seen while the vehicle still falls
    assert px4.seq.phase is Phase.ABORTED and not px4.seq.success
    assert px4.seq.reason.startswith("PX4 disarmed the vehicle in flight")


def test_disarmed_on_the_ground_during_takeoff_says_so():
    px4 = make(mission=simple_mission(takeoff_m=2.0, hold_s=1.0), px4={"auto_disarm_s": None})
    px4.hover = 0.85  # cannot lift off
    # PX4 (or the pilot's kill switch) disarms it after a few seconds on the ground
    px4.hooks.append((lambda p: p.seq.phase is Phase.MISSION and p.t - p.phase_entries(Phase.MISSION)[0] > 3.0,
                      lambda p: p.set_armed(False)))
    px4.run(60.0)
    assert px4.z == 0.0
    assert px4.seq.phase is Phase.ABORTED
    assert px4.seq.reason.startswith("PX4 disarmed the vehicle on the ground (mode OFFBOARD)")


def test_step_timeout_lands_and_reports_mission_failure():
    # the envelope watch (which would land it first, test_closing) held off: the step's own timeout
    px4 = make(mission=simple_mission(takeoff_m=2.0, hold_s=1.0), envelope_saturation_s=1e6)
    px4.auto_disarm_s = None
    px4.hover = 0.85  # a vehicle that cannot lift off at the 0.8 thrust clamp never reaches the altitude
    px4.run(120.0)
    assert px4.seq.done and not px4.seq.success
    assert px4.seq.phase is Phase.DONE
    assert "takeoff 2 m) not settled within 19 s" in px4.seq.reason


def test_a_vehicle_that_cannot_lift_off_is_said_outside_the_envelope_and_failsafed():
    px4 = make(mission=simple_mission(takeoff_m=2.0, hold_s=1.0))
    px4.auto_disarm_s = None
    px4.hover = 0.85
    px4.run(60.0)
    assert px4.seq.phase is Phase.FAILSAFE and not px4.seq.success  # PX4 lands it from here
    said = [r for r in px4.reasons() if "outside the flight envelope" in r]
    assert said and "collective at its maximum" in said[0], px4.reasons()
    assert px4.z == 0.0  # never got up


def test_the_stream_waits_until_the_bridge_shows_our_setpoints_forwarded():
    px4 = make()
    px4.gate = "forwarded"
    px4.run(80.0)
    assert px4.seq.success, px4.reasons()
    assert not any("streaming, but" in r for r in px4.reasons())
    assert px4.seq.result().first_setpoint_to_armed_s < 1.5


@pytest.mark.parametrize(("fate", "holder", "said"), [
    ("refused", None, r"the bridge refuses our setpoints \(.* refused; last: stale: they arrive 180 ms old"),
    ("unheard", None, "the bridge has heard none of our setpoints .*may this identity publish"),
    ("unheard", "intruder@1", "the vehicle is held by another setpoint source: intruder@1"),
])
def test_a_stream_the_bridge_refuses_never_asks_for_offboard_and_says_why(fate, holder, said):
    import re
    px4 = make(start_timeout_s=5.0)
    px4.gate, px4.sp_holder = fate, holder
    if holder is not None:
        px4.sp_counts = [0, 0]
        px4.gate = "refused"
        px4.sp_reason = "other_source"
    px4.run(30.0)
    assert px4.seq.done and not px4.seq.success
    assert "set_mode" not in [c[1] for c in px4.commands] and "arm" not in [c[1] for c in px4.commands]
    assert any(re.search(said, r) for r in px4.reasons()), px4.reasons()[-3:]


@pytest.mark.parametrize(("fate", "reason", "said"), [
    ("refused", "stale", "the bridge refused .* of our setpoints in 1.0 s, forwarded \\d+ \\(last: stale: they arrive "
                         "180 ms old"),
    ("refused", "other_source", "last: other_source: the vehicle is held by"),
    ("unheard", "", "the bridge heard \\d+ of our .* setpoints in 1.0 s"),
])
def test_setpoints_refused_in_flight_end_in_failsafe_land(fate, reason, said):
    import re
    px4 = make(mission=quick_mission(hold_s=30.0))
    px4.gate = "forwarded"
    in_flight(px4)
    t0 = px4.t
    px4.gate, px4.sp_reason = fate, reason
    px4.run(3.0, until=lambda p: p.seq.phase is Phase.FAILSAFE)
    assert px4.seq.phase is Phase.FAILSAFE
    assert 0.4 <= px4.t - t0 <= 1.5  # most of one watch window refused
    assert re.search(said, px4.seq.reason), px4.seq.reason
    assert [c[1] for c in px4.commands][-1] == "land"


def test_a_few_refusals_in_flight_are_tolerated():
    px4 = make(mission=quick_mission(hold_s=8.0))
    px4.gate = "forwarded"
    in_flight(px4)
    px4.sp_counts[1] += 3  # three stale ones (a scheduling hiccup)
    px4.run(80.0)
    assert px4.seq.success, px4.reasons()


def test_ride_through_must_start_before_the_estimate_goes_stale():
    with pytest.raises(ValueError, match="ride_through_after_s"):
        SequencerConfig(ride_through_after_s=0.7, estimate_timeout_s=0.6).validate()


def test_our_attitude_estimate_far_from_px4s_hands_the_vehicle_to_px4s_land():
    """PX4's own attitude says 30 deg of roll while our estimate says level (one of the two has lost
    the vehicle): after attitude_disagree_s, FAILSAFE (PX4 lands on its own estimate), said in one line."""
    from schemas.messages import Px4Attitude

    px4 = make(mission=simple_mission(takeoff_m=2.0, hold_s=20.0))
    roll = {"rad": 0.0}

    def feed(p):
        p._take(p.seq.on_px4_attitude(Px4Attitude(t_us=p.px4_us(), q_wxyz=(1.0, 0.0, 0.0, 0.0), roll_rad=roll["rad"],
                                                  pitch_rad=0.0, yaw_rad=0.0, rollspeed_rad_s=0.0,
                                                  pitchspeed_rad_s=0.0, yawspeed_rad_s=0.0), p.t))
        if p.seq.phase is Phase.MISSION and p.t - p.phase_entries(Phase.MISSION)[0] > 5.0:
            roll["rad"] = 0.52
        p.hooks.append((lambda q: True, feed))  # every step

    px4.hooks.append((lambda q: True, feed))
    px4.run(60.0, until=lambda p: p.seq.phase is Phase.FAILSAFE)
    assert px4.seq.phase is Phase.FAILSAFE
    said = [r for r in px4.reasons() if "differs from PX4's" in r]
    assert said and "PX4's (roll 30, pitch 0 deg) by more than 15 deg" in said[0], px4.reasons()
    t_off = px4.phase_entries(Phase.MISSION)[0] + 5.0
    assert t_off + 0.5 <= px4.phase_entries(Phase.FAILSAFE)[0] <= t_off + 0.7
