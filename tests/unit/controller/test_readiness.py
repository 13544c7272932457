"""Whether PX4 is ready for the stream (services/controller/readiness.py): its pre-arm checks,
the uptime guess when it does not report them, the heartbeat alignment. Directly on
:class:`Readiness` first, then through the sequencer against the scripted PX4."""

from __future__ import annotations

import pytest

from schemas.messages import VehicleStatus
from services.controller.readiness import Readiness
from services.controller.sequencer import Phase
from services.controller.sequencer_config import SequencerConfig
from tests.unit.controller.sequencer_rig import make


def _status(prearm_ok: bool | None, mode: str = "AUTO_LOITER") -> VehicleStatus:
    return VehicleStatus(link_up=True, nav_state_name=mode, prearm_ok=prearm_ok)


def test_prearm_checks_failing_hold_the_stream_back_for_at_most_prearm_wait_max_s():
    r = Readiness(SequencerConfig(prearm_wait_max_s=3.0))
    assert r.not_ready(10.0, _status(False), 60.0, None) == (
        "prearm", "waiting for PX4's pre-arm checks to pass (SYS_STATUS: not ready to arm)")
    assert r.not_ready(12.9, _status(False), 60.0, None) is not None
    assert r.not_ready(13.0, _status(False), 60.0, None) is None  # then asked anyway: PX4 says why
    assert r.not_ready(13.1, _status(True), 60.0, None) is None
    assert r.not_ready(14.0, _status(False), 60.0, None) is not None  # failing again: a new wait


def test_prearm_false_in_offboard_does_not_hold_the_stream():
    # in OFFBOARD PX4 reports not ready until our stream gives it the offboard signal
    assert Readiness(SequencerConfig()).not_ready(0.0, _status(False, "OFFBOARD"), 60.0, None) is None


def test_without_a_prearm_report_the_uptime_decides():
    r = Readiness(SequencerConfig(min_px4_uptime_s=5.5))
    kind, why = r.not_ready(0.0, _status(None), 2.04, None)
    assert kind == "boot" and why.startswith("waiting for PX4 to finish booting (up 2.0 s; PX4 refuses arming")
    assert r.not_ready(0.0, _status(None), 5.5, None) is None
    assert r.not_ready(0.0, _status(True), 0.5, None) is None  # the report replaces the guess
    assert Readiness(SequencerConfig(min_px4_uptime_s=0.0)).not_ready(0.0, _status(None), 0.5, None) is None


def test_heartbeat_alignment_times_the_stream_before_the_next_heartbeat():
    cfg = SequencerConfig(heartbeat_lead_s=0.25, stream_s=0.1, heartbeat_period_s=1.0)
    r = Readiness(cfg)
    # heartbeat at 10.0: OFFBOARD is to be asked at 10.75, so the stream starts at 10.65
    assert r.not_ready(10.1, _status(True), 60.0, 10.0)[0] == "heartbeat"
    assert r.not_ready(10.64, _status(True), 60.0, 10.0) is None  # within one idle period of it
    assert r.not_ready(10.1, _status(True), 60.0, None) is None  # no heartbeat seen: no alignment
    assert r.not_ready(14.0, _status(True), 60.0, 10.0) is None  # an old heartbeat: no alignment
    assert Readiness(SequencerConfig()).not_ready(10.1, _status(True), 60.0, 10.0) is None  # off by default


def test_waits_for_px4_to_finish_booting_before_streaming():
    px4 = make(px4={"uptime0_s": 0.0})  # controller and PX4 start together
    px4.run(30.0, until=lambda p: p.seq.phase is Phase.ARM)
    assert px4.setpoints[0][0] >= 5.5
    assert any(r.startswith("waiting for PX4 to finish booting (up 0.") for r in px4.reasons())
    # and the reason was published once, not on every estimate
    assert len([r for r in px4.reasons() if "finish booting" in r]) == 1
    px4.run(60.0)
    assert px4.seq.success


def test_waits_for_px4_prearm_checks_when_px4_reports_them():
    # PX4 booted long ago (no uptime wait) but its pre-arm checks pass only at t = 8 s.
    px4 = make(px4={"prearm_after_s": 8.0})
    px4.run(30.0, until=lambda p: p.seq.phase is Phase.ARM)
    assert px4.setpoints[0][0] >= 8.0
    assert "waiting for PX4's pre-arm checks to pass (SYS_STATUS: not ready to arm)" in px4.reasons()
    px4.run(60.0)
    assert px4.seq.success


def test_prearm_failing_for_long_tries_anyway_to_get_px4s_reason():
    # PX4 keeps reporting its checks failing: after prearm_wait_max_s the controller streams
    # and asks anyway, so the refusal (and its reason text) tells the user what is wrong.
    px4 = make(px4={"prearm_after_s": 1e9}, prearm_wait_max_s=3.0)
    px4.run(20.0, until=lambda p: p.seq.phase is Phase.ARM)
    assert 3.0 <= px4.setpoints[0][0] < 4.5


def test_prearm_report_replaces_the_uptime_guess():
    # PX4 just booted but reports its checks passing at 1 s: no 5.5 s uptime wait.
    px4 = make(px4={"uptime0_s": 0.0, "prearm_after_s": 1.0})
    px4.run(30.0, until=lambda p: p.seq.phase is Phase.ARM)
    assert 1.0 <= px4.setpoints[0][0] < 3.0
    assert not any("finish booting" in r for r in px4.reasons())


def test_stream_timed_so_offboard_is_requested_just_before_a_heartbeat():
    # for a bridge that confirms modes on PX4's 1 Hz heartbeats only (off by default: ours asks
    # PX4 for a heartbeat after each command)
    px4 = make(px4={"heartbeat_age": True}, heartbeat_lead_s=0.25)
    stream_s = px4.seq.cfg.stream_s
    px4.run(30.0, until=lambda p: p.seq.phase is Phase.MISSION)
    t_mode = next(t for t, c, _ in px4.commands if c == "set_mode")
    next_hb = min(h for h in px4.heartbeats if h > t_mode)
    assert next_hb - t_mode == pytest.approx(0.25, abs=0.025)
    t_first = px4.setpoints[0][0]
    assert t_mode - t_first == pytest.approx(stream_s, abs=0.025)
    # armed (status, i.e. heartbeat) 1 s after that heartbeat
    armed_seen = next(t for t, st in px4.statuses if st.armed)
    assert armed_seen - t_first < stream_s + 0.25 + 1.0 + 0.25
    assert any("timing the stream" in r for r in px4.reasons())


def test_without_heartbeat_alignment_the_wait_can_be_a_second_longer():
    # the same, alignment off: the mode waits for whatever heartbeat comes next
    px4 = make(px4={"heartbeat_age": True}, heartbeat_lead_s=0.0)
    px4.run(30.0, until=lambda p: p.seq.phase is Phase.MISSION)
    t_mode = next(t for t, c, _ in px4.commands if c == "set_mode")
    next_hb = min(h for h in px4.heartbeats if h > t_mode)
    assert next_hb - t_mode > 0.3
    assert not any("timing the stream" in r for r in px4.reasons())
