"""The emulated PX4's MAVLink link on a SimCore, without processes or sockets: PX4's byte-wise
parameters and its STATUSTEXT queue (texts wait for a GCS, bounded, stale ones dropped)."""

from __future__ import annotations

import struct

from services.px4 import mavlink as mav
from services.sim.core import SimCore
from services.sim.mavlink_link import STATUSTEXT_QUEUE_LEN, MavlinkLink
from services.sim.params import SimParams

GCS, ONBOARD = mav.MAV_TYPE_GCS, mav.MAV_TYPE_ONBOARD_CONTROLLER


class FakeSock:
    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def sendto(self, data: bytes, addr) -> None:
        self.frames.append(bytes(data))


class Rig:
    def __init__(self, **params) -> None:
        self.core = SimCore(SimParams(boot_arming_delay_s=0.2, **params), seed=1)
        self.sock = FakeSock()
        self.link = MavlinkLink(self.core, self.sock, ("127.0.0.1", 14540))  # type: ignore[arg-type]
        self.peer = mav.MAVLink(None, 255, 190)
        self.rx = mav.MAVLink(None, 1, 1)
        self.mono = 0.0

    def send(self, msg) -> None:
        buf = msg.pack(self.peer)
        self.peer.seq = (self.peer.seq + 1) % 256
        self.link.receive(buf, ("127.0.0.1", 14540))

    def heartbeat(self, hb_type: int = GCS) -> None:
        self.send(self.peer.heartbeat_encode(hb_type, 8, 0, 0, 0, 3))

    def run(self, seconds: float) -> None:
        """Advance the core (and the link's wall clock with it), as the real-time loop does."""
        core = self.core
        for _ in range(round(seconds * core.p.physics_hz / core.base_div)):
            core.advance(core.base_div)
            self.mono += core.base_div / core.p.physics_hz
            self.link.mono_s = self.mono
            self.link.after_steps()

    def received(self, mtype: str) -> list:
        out = []
        for f in self.sock.frames:
            for m in self.rx.parse_buffer(f) or []:
                if m.get_type() == mtype:
                    out.append(m)
        self.sock.frames.clear()
        return out

    def texts(self) -> list[str]:
        return [m.text for m in self.received("STATUSTEXT")]

    def arm(self) -> None:
        self.send(self.peer.command_long_encode(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))


def test_int32_params_travel_bytewise_like_px4():
    r = Rig()
    r.send(r.peer.param_request_read_encode(1, 1, b"NAV_RCL_ACT", -1))
    (pv,) = r.received("PARAM_VALUE")
    assert pv.param_type == mav.MAV_PARAM_TYPE_INT32
    assert mav.param_value_raw(pv) == struct.pack("<i", 2)  # the int32's bytes, not the float 2.0
    # PARAM_SET of an INT32: the 4 bytes are the value
    r.link.receive(mav.pack_param_set(r.peer, 1, 1, "NAV_RCL_ACT", struct.pack("<i", 3), mav.MAV_PARAM_TYPE_INT32),
                   None)
    (pv,) = r.received("PARAM_VALUE")
    assert r.core.ap.params["NAV_RCL_ACT"] == 3 and mav.param_value_raw(pv) == struct.pack("<i", 3)
    # a REAL32 travels as the float
    r.send(r.peer.param_set_encode(1, 1, b"COM_OF_LOSS_T", 0.5, mav.MAV_PARAM_TYPE_REAL32))
    (pv,) = r.received("PARAM_VALUE")
    assert pv.param_value == 0.5 and r.core.ap.params["COM_OF_LOSS_T"] == 0.5


def test_texts_wait_for_a_gcs_heartbeat_then_arrive():
    r = Rig()
    r.run(0.1)  # inside the boot window: arming is refused with a reason
    r.heartbeat(ONBOARD)
    r.arm()
    r.run(0.1)
    assert r.texts() == []  # an onboard controller hears no reasons ...
    r.heartbeat(GCS)
    r.run(0.05)
    assert r.texts() == ["Preflight Fail: heading estimate not stable"]  # ... the GCS gets the queued one
    r.send(r.peer.command_long_encode(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0))  # OFFBOARD
    r.arm()  # connected: straight out (no offboard signal)
    r.run(0.02)
    assert r.texts() == ["Arming denied: Resolve system health failures first"[:50], "t"]


def test_text_queue_keeps_the_last_8_and_drops_stale_ones():
    r = Rig()
    r.run(0.3)
    ap = r.core.ap
    for i in range(STATUSTEXT_QUEUE_LEN + 3):
        ap._text(r.core.t_us, mav.MAV_SEVERITY_INFO, f"text {i}")
    r.run(0.02)
    assert r.texts() == []
    r.heartbeat(GCS)
    r.run(0.02)
    assert r.texts() == [f"text {i}" for i in range(3, STATUSTEXT_QUEUE_LEN + 3)]
    assert r.link.counters["statustext_overwritten"] == 3
    # a text raised while nobody listens and older than 5 s when a GCS comes is not sent
    r.run(3.5)  # the GCS times out (3 s without its heartbeat)
    ap._text(r.core.t_us, mav.MAV_SEVERITY_INFO, "old")
    r.run(4.0)
    ap._text(r.core.t_us, mav.MAV_SEVERITY_INFO, "recent")
    r.run(1.2)
    r.heartbeat(GCS)
    r.run(0.02)
    assert r.texts() == ["recent"]
    assert r.link.counters["statustext_stale"] == 1
