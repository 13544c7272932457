"""The bridge's pure parts toward the vehicle: setpoints (outbound.py) into real MAVLink bytes, the
ground-station filter (gcs.py) on real MAVLink bytes, the stream requests and SIH origin
(streams.py) and the command desk (desk.py) on their ports. No sockets, no Zenoh."""

from __future__ import annotations

import logging

from schemas.codec import encode
from schemas.messages import AttitudeSetpoint, PositionSetpoint, VehicleCommandRequest
from services.px4 import mavlink as mav
from services.px4_bridge import commands
from services.px4_bridge.desk import CommandDesk
from services.px4_bridge.gate import SetpointGate
from services.px4_bridge.mavlink import streams
from services.px4_bridge.mavlink.gcs import GcsFilter
from services.px4_bridge.mavlink.setpoints import MavlinkSetpoints
from services.px4_bridge.outbound import SetpointForwarder
from services.runtime import now_us


class Rig:
    def __init__(self, link_up: bool = True, send_ok: bool = True):
        self.enc = mav.MAVLink(None, 245, 190)
        self.sent: list[bytes] = []
        self.malformed: list[tuple[str, str]] = []
        self.refused: list[tuple[str, str, str, str]] = []
        self.send_ok = send_ok
        mavlink = MavlinkSetpoints(self.send_packed, lambda: (1, 1), lambda: 123_456)
        self.fwd = SetpointForwarder(SetpointGate(), mavlink, lambda: link_up, now_us,
                                     lambda k, why: self.malformed.append((k, why)), lambda *a: self.refused.append(a))

    def send_packed(self, packer) -> bool:
        self.sent.append(packer(self.enc))
        return self.send_ok

    def parsed(self) -> list:
        p = mav.MAVLink(None, 1, 1)
        return [m for buf in self.sent for m in p.parse_buffer(buf) or []]


def test_an_attitude_setpoint_goes_out_once_as_set_attitude_target():
    r = Rig()
    payload = encode(AttitudeSetpoint(t_us=now_us(), q_wxyz=(1.0, 0.0, 0.0, 0.0), thrust=0.42, source="controller"))
    r.fwd.attitude("uav/1/cmd/attitude_setpoint", payload)
    r.fwd.attitude("uav/1/cmd/attitude_setpoint", payload)  # the same one again: a duplicate
    (m,) = r.parsed()
    assert m.get_type() == "SET_ATTITUDE_TARGET" and m.target_system == 1 and m.time_boot_ms == 123_456
    assert abs(m.thrust - 0.42) < 1e-6 and list(m.q) == [1.0, 0.0, 0.0, 0.0]
    snap = r.fwd.snapshot()
    assert snap.forwarded == 1 and snap.rejections == {"duplicate": 1} and snap.holder == "controller"
    assert [x[2] for x in r.refused] == ["duplicate"]


def test_a_position_setpoint_goes_out_as_set_position_target_local_ned():
    r = Rig()
    r.fwd.position("k", encode(PositionSetpoint(t_us=now_us(), x_ned_m=1.0, y_ned_m=2.0, z_ned_m=-5.0,
                                                yaw_rad=0.5, source="c")))
    (m,) = r.parsed()
    assert m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert (m.x, m.y, m.z) == (1.0, 2.0, -5.0) and abs(m.yaw - 0.5) < 1e-6


def test_malformed_bad_and_linkless_setpoints_never_leave_and_are_counted():
    r = Rig(link_up=False)
    r.fwd.attitude("k", b"\x00junk")
    r.fwd.attitude("k", encode(AttitudeSetpoint(t_us=now_us(), q_wxyz=(1.0, 0.0, 0.0, 0.0), thrust=float("nan"))))
    r.fwd.attitude("k", encode(AttitudeSetpoint(t_us=now_us(), q_wxyz=(1.0, 0.0, 0.0, 0.0), thrust=0.5)))
    assert r.sent == []
    assert r.malformed and r.malformed[0][0] == "k"
    assert r.fwd.snapshot().rejections == {"malformed": 1, "non_finite": 1, "link_down": 1}


def test_a_failed_send_is_counted():
    r = Rig(send_ok=False)
    r.fwd.attitude("k", encode(AttitudeSetpoint(t_us=now_us(), q_wxyz=(1.0, 0.0, 0.0, 0.0), thrust=0.5)))
    assert len(r.sent) == 1 and r.fwd.send_errors == 1


def test_the_ground_station_may_send_anything_but_setpoints():
    gcs = mav.MAVLink(None, 255, 190)
    m = mav.mavlink
    hb = m.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(gcs)
    sp = m.MAVLink_set_attitude_target_message(0, 1, 1, 0, [1, 0, 0, 0], 0, 0, 0, 0.9).pack(gcs)
    pos = m.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0, 0, 0, -5, 0, 0, 0, 0, 0, 0, 0, 0).pack(gcs)
    f = GcsFilter(245, 190)
    out = f.from_gcs(hb + sp + pos)
    assert out == [bytes(hb)] and f.setpoints_dropped == 2 and f.parse_errors == 0
    assert f.from_gcs(b"\xfd\x09garbage") == []


def _outcome(ok=True, value=None, message="ok"):
    return commands.Outcome(ok=ok, result=0 if ok else 4, result_name="ACCEPTED" if ok else "FAILED",
                            message=message, param_value=value)


def test_stream_requests_count_what_px4_accepted_and_stop_when_told():
    asked = []

    def run(spec):
        asked.append(spec.what)
        return _outcome(ok=len(asked) != 2, message="refused")

    r = streams.request_streams(((31, "A", 50.0), (32, "B", 10.0), (33, "C", 0.0), (34, "D", 5.0)), run, lambda: True)
    assert r.accepted == 2 and r.failed == [("B", "refused")] and len(asked) == 3  # C (0 Hz) left alone
    assert streams.request_streams(((31, "A", 50.0),), run, lambda: False).accepted == 0


class _Truth:
    def __init__(self):
        self.origin = None

    def set_origin(self, *v, source):
        self.origin = (v, source)

    def fallback_origin(self):
        self.origin = "first sample"


def test_sih_origin_from_its_parameters_or_the_first_sample():
    t = _Truth()
    streams.fetch_truth_origin(t, lambda spec: _outcome(value=47.0), attempts=1, param_types={})
    assert t.origin == ((47.0, 47.0, 47.0), "SIH_LOC_LAT0/LON0/H0")
    t = _Truth()
    streams.fetch_truth_origin(t, lambda spec: _outcome(ok=False), attempts=1, param_types={})
    assert t.origin == "first sample"


class _Vehicle:
    armed, landed_state = True, 2  # in the air


def _desk(link_down="", ran=None):
    stats = {k: 0 for k in ("commands", "commands_ok", "commands_busy", "commands_expired", "commands_unauthorised")}

    def run(spec, t0):
        ran.append(spec.what)
        return _outcome()

    return CommandDesk(run, lambda: link_down, _Vehicle(), {}, stats, logging.getLogger("t"), attempts=1,
                       confirm=False, mesh_authenticated=True), stats


def test_the_desk_refuses_a_forced_disarm_in_the_air_from_the_controller_and_runs_a_land():
    ran: list = []
    desk, stats = _desk(ran=ran)
    res = desk.answer(VehicleCommandRequest(command="disarm", force=True, pub_us=now_us()))
    assert not res.ok and res.result_name == "UNAUTHORISED" and ran == []
    assert desk.answer(VehicleCommandRequest(command="land", pub_us=now_us())).ok and len(ran) == 1
    assert stats["commands"] == 2 and stats["commands_unauthorised"] == 1 and stats["commands_ok"] == 1


def test_the_desk_sends_nothing_when_expired_or_linkless():
    ran: list = []
    desk, stats = _desk(ran=ran)
    res = desk.answer(VehicleCommandRequest(command="land", timeout_s=1.0, pub_us=now_us() - 60_000_000))
    assert res.result_name == "EXPIRED" and stats["commands_expired"] == 1
    desk, _ = _desk(link_down="no PX4 heartbeat for 4.0 s", ran=ran)
    res = desk.answer(VehicleCommandRequest(command="land", pub_us=now_us()))
    assert not res.ok and "link to PX4 is down (no PX4 heartbeat for 4.0 s)" in res.message
    assert ran == []
