"""The bridge's shell in this process (a real Zenoh session, real UDP, the scripted PX4 peer):
the command queue (one command per id at a time, never sent after its caller gave up), counters
that other threads may iterate, and the order of shutdown."""

from __future__ import annotations

import threading
import time

import pytest

from harness.processes import free_port_base, free_udp_port, stack_env, wait_until
from harness.px4_peer import Px4Peer
from schemas.messages import VehicleCommandRequest
from services.px4 import mavlink as mav
from services.px4_bridge.config import build_parser, config_from_args
from services.px4_bridge.mavlink.bridge import Bridge
from services.px4_bridge.mavlink.transport import UdpTransport
from services.runtime import Service, now_us

OUR_THREADS = ("mavlink-rx", "tick", "streams", "gcs-forward")


def _conf(port: int, *extra: str):
    env = stack_env(free_port_base(), FLIGHTSTACK_LOG_LEVEL="WARNING")
    args = build_parser().parse_args(["--mavlink", f"udpin:127.0.0.1:{port}", "--no-stream-requests", *extra])
    return config_from_args(args, env=env)


class _Rig:
    def __init__(self, transport=None, peer: bool = True, *extra: str) -> None:
        self.port = free_udp_port() if transport is None else transport.endpoint.port
        self.conf = _conf(self.port, *extra)
        self.svc = Service("px4_bridge", self.conf.runtime, install_signal_handlers=False).__enter__()
        self.bridge = Bridge(self.conf, self.svc, transport=transport)
        self.peer = Px4Peer(self.port).start() if peer else None

    def close(self) -> None:
        try:
            self.svc.close()
        finally:
            if self.peer is not None:
                self.peer.stop()


@pytest.fixture
def rig():
    r = _Rig()
    r.bridge.start()
    try:
        wait_until(lambda: r.bridge.link.up and r.bridge.pin.system == 1, 15, "link up")
        yield r
    finally:
        r.close()


class _SlowRecvUdp(UdpTransport):
    """A transport whose receive takes a while to return (as a TCP connect attempt may, 1 s)."""

    def __init__(self, port: int) -> None:
        from services.px4_bridge.mavlink.transport import parse_connection

        super().__init__(parse_connection(f"udpin:127.0.0.1:{port}"))
        self.alive_at_close: list[str] | None = None

    def recv(self, timeout_s: float):
        time.sleep(0.4)
        return super().recv(0.001)

    def close(self) -> None:
        self.alive_at_close = sorted(t.name for t in threading.enumerate()
                                     if t.name.startswith("px4_bridge-") and t.name.split("-", 1)[1] in OUR_THREADS)
        super().close()


def test_a_second_command_with_the_same_id_is_busy_and_never_sent_late(rig):
    rig.peer.silent_commands = {mav.MAV_CMD_COMPONENT_ARM_DISARM}
    results: dict[str, tuple[object, float]] = {}
    t0 = time.monotonic()

    def ask(name: str, command: str, delay_s: float, timeout_s: float) -> None:
        time.sleep(delay_s)
        res = rig.bridge.handle_command(VehicleCommandRequest(command=command, timeout_s=timeout_s, pub_us=now_us()))
        results[name] = (res, time.monotonic() - t0)

    threads = [threading.Thread(target=ask, args=("first", "arm", 0.0, 3.0)),
               threading.Thread(target=ask, args=("second", "disarm", 0.2, 1.0))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(20)
    (first, t_first), (second, t_second) = results["first"], results["second"]
    assert not first.ok and first.result_name == "TIMEOUT" and first.attempts == 3
    assert not second.ok and second.result_name == "BUSY" and second.attempts == 0, second.message
    assert second.message.startswith("busy: another command is in progress (arming); disarming not sent")
    # the second was answered at the end of its own 1 s, while the first was still running
    assert 1.0 <= t_second < t_first, (t_second, t_first)
    time.sleep(0.5)
    sent = [r.msg for r in rig.peer.records("COMMAND_LONG") if r.msg.command == 400]
    assert [m.param1 for m in sent] == [1.0, 1.0, 1.0]  # the first's three attempts; no disarm ever left
    rig.bridge._update_counters()
    assert rig.svc.counters["commands_busy"] == 1


def test_a_command_that_waited_gets_only_the_time_left():
    r = _Rig()
    r.bridge.start()
    try:
        wait_until(lambda: r.bridge.link.up, 15, "link up")
        r.peer.silent_commands = {mav.MAV_CMD_COMPONENT_ARM_DISARM}
        # another arming holds the id for its 1 s (PX4 stays silent)
        first = threading.Thread(target=r.bridge.handle_command,
                                 args=(VehicleCommandRequest(command="arm", timeout_s=1.0, pub_us=now_us()),))
        first.start()
        time.sleep(0.05)
        t0 = time.monotonic()
        res = r.bridge.handle_command(VehicleCommandRequest(command="arm", timeout_s=2.0, pub_us=now_us()))
        took = time.monotonic() - t0
        assert not res.ok and res.result_name == "TIMEOUT"
        assert took < 2.0 + 0.5, took  # 1 s waiting + the 1 s left, not 1 s + a fresh 2 s
        assert "it first waited" in res.message, res.message
        sent = [x for x in r.peer.records("COMMAND_LONG") if x.msg.command == 400]
        assert sent and all(x.t - t0 <= 2.0 + 0.2 for x in sent)
        first.join(1.0)
    finally:
        r.close()


def test_a_request_older_than_its_timeout_is_refused_not_sent(rig):
    res = rig.bridge.handle_command(VehicleCommandRequest(command="arm", timeout_s=1.0, pub_us=now_us() - 5_000_000))
    assert not res.ok and res.result_name == "EXPIRED" and res.attempts == 0
    assert res.message.startswith("arming not sent: expired before it could be sent: the request is 5.0 s old")
    res = rig.bridge.handle_command(VehicleCommandRequest(command="arm", timeout_s=120.0, pub_us=now_us()))
    assert not res.ok and "absurd" in res.message
    res = rig.bridge.handle_command(VehicleCommandRequest(command="set_param", param_name="MPC_XY_VEL_MAX",
                                                          param_value=float("nan"), pub_us=now_us()))
    assert not res.ok and "param_value nan must be a finite number" in res.message
    time.sleep(0.3)
    assert not [x for x in rig.peer.records() if x.name in ("COMMAND_LONG", "PARAM_SET")]
    rig.bridge._update_counters()
    assert rig.svc.counters["commands_expired"] == 1


def test_counters_have_a_fixed_set_of_keys_so_other_threads_can_iterate_them():
    r = _Rig(peer=False)
    try:
        b = r.bridge
        keys_before = set(b.stats), set(b.rx.stats)
        b.pin.system = 1

        def broken_handler(m, rx_us, now, wall_ns, events):
            raise ValueError("a bug in a handler")

        b.rx._handlers[mav.MSG_HEARTBEAT] = broken_handler
        enc = mav.MAVLink(None, 1, 1)
        b.handle_datagram(enc.heartbeat_encode(2, 12, 0x1D, 0, 3).pack(enc))
        b.handle_datagram(b"\xfd\x09garbage that is no MAVLink")
        assert b.rx.stats["handler_errors"] == 1
        # written, never added, while the tick thread reads them
        assert (set(b.stats), set(b.rx.stats)) == keys_before
        b._update_counters()
        assert r.svc.counters["handler_errors"] == 1
    finally:
        r.close()


def test_shutdown_joins_the_bridges_threads_before_closing_the_link():
    tr = _SlowRecvUdp(free_udp_port())
    r = _Rig(transport=tr, peer=False)
    r.bridge.start()
    time.sleep(0.5)
    r.close()
    assert tr.alive_at_close == []
