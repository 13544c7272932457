"""Setpoints from payload to MAVLink bytes through the forwarder (outbound.py) and the MAVLink
sender: sent once, refusals and failed sends counted. No sockets, no Zenoh."""

from __future__ import annotations

from schemas.codec import encode
from schemas.messages import AttitudeSetpoint, PositionSetpoint
from services.px4 import mavlink as mav
from services.px4_bridge.gate import SetpointGate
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
        # the gate's clock stands still 1 ms after the setpoints' time: a slow moment of a loaded
        # machine (a first pack, a collection) once made one 118 ms "stale"
        self.t0 = now_us()
        self.fwd = SetpointForwarder(SetpointGate(), mavlink, lambda: link_up, lambda: self.t0 + 1_000,
                                     lambda k, why: self.malformed.append((k, why)), lambda *a: self.refused.append(a))

    def send_packed(self, packer) -> bool:
        self.sent.append(packer(self.enc))
        return self.send_ok

    def parsed(self) -> list:
        p = mav.MAVLink(None, 1, 1)
        return [m for buf in self.sent for m in p.parse_buffer(buf) or []]


def test_an_attitude_setpoint_goes_out_once_as_set_attitude_target():
    r = Rig()
    payload = encode(AttitudeSetpoint(t_us=r.t0, q_wxyz=(1.0, 0.0, 0.0, 0.0), thrust=0.42, source="controller"))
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
    r.fwd.position("k", encode(PositionSetpoint(t_us=r.t0, x_ned_m=1.0, y_ned_m=2.0, z_ned_m=-5.0,
                                                yaw_rad=0.5, source="c")))
    (m,) = r.parsed()
    assert m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert (m.x, m.y, m.z) == (1.0, 2.0, -5.0) and abs(m.yaw - 0.5) < 1e-6


def test_malformed_bad_and_linkless_setpoints_never_leave_and_are_counted():
    r = Rig(link_up=False)
    r.fwd.attitude("k", b"\x00junk")
    r.fwd.attitude("k", encode(AttitudeSetpoint(t_us=r.t0, q_wxyz=(1.0, 0.0, 0.0, 0.0), thrust=float("nan"))))
    r.fwd.attitude("k", encode(AttitudeSetpoint(t_us=r.t0, q_wxyz=(1.0, 0.0, 0.0, 0.0), thrust=0.5)))
    assert r.sent == []
    assert r.malformed and r.malformed[0][0] == "k"
    assert r.fwd.snapshot().rejections == {"malformed": 1, "non_finite": 1, "link_down": 1}


def test_a_failed_send_is_counted():
    r = Rig(send_ok=False)
    r.fwd.attitude("k", encode(AttitudeSetpoint(t_us=r.t0, q_wxyz=(1.0, 0.0, 0.0, 0.0), thrust=0.5)))
    assert len(r.sent) == 1 and r.fwd.send_errors == 1
