"""The byte pipes to the autopilot (mavlink/transport.py): connection strings, and TCP and serial
transports used from several threads while the connection keeps dropping."""

from __future__ import annotations

import os
import socket
import sys
import threading
import time

import pytest

from harness.px4_peer import PtyIO
from services.px4_bridge.mavlink.transport import SerialTransport, TcpTransport, parse_connection


@pytest.mark.parametrize(("text", "kind", "where"), [
    ("udpin:127.0.0.1:14540", "udpin", ("127.0.0.1", 14540)),
    ("udp:0.0.0.0:14550", "udpin", ("0.0.0.0", 14550)),
    ("udpout:10.0.0.2:14580", "udpout", ("10.0.0.2", 14580)),
    ("tcp:localhost:5760", "tcp", ("localhost", 5760)),
])
def test_network_connection_strings(text, kind, where):
    ep = parse_connection(text)
    assert ep.kind == kind and (ep.host, ep.port) == where and str(ep) == f"{kind}:{where[0]}:{where[1]}"


def test_serial_connection_strings():
    ep = parse_connection("/dev/ttyACM0:921600")
    assert ep.kind == "serial" and ep.device == "/dev/ttyACM0" and ep.baud == 921600
    assert parse_connection("serial:/dev/ttyUSB0", baud=57600).baud == 57600
    assert parse_connection("/dev/ttyS1").baud == 921600


@pytest.mark.parametrize("bad", ["", "udpin:14540", "udpin:host:port", "bogus:1.2.3.4:5", "udpout:h:0",
                                 "serial:", "serial:/dev/x:fast", "tcp:h:70000"])
def test_bad_connection_strings_raise_value_error(bad):
    with pytest.raises(ValueError):
        parse_connection(bad)


DURATION_S = 1.5


@pytest.fixture
def tiny_switch_interval():
    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    try:
        yield
    finally:
        sys.setswitchinterval(old)


def _run_threads(fns: list, duration_s: float) -> list[BaseException]:
    """Run each fn() in a loop on its own thread for duration_s; the exceptions that escaped."""
    errors: list[BaseException] = []
    stop = threading.Event()

    def loop(fn) -> None:
        while not stop.is_set():
            try:
                fn()
            except BaseException as exc:  # that is what the test looks for
                errors.append(exc)
                return

    threads = [threading.Thread(target=loop, args=(fn,), daemon=True) for fn in fns]
    for t in threads:
        t.start()
    time.sleep(duration_s)
    stop.set()
    for t in threads:
        t.join(5)
    return errors


class _DroppingServer:
    """Accepts connections, reads and discards; each connection is closed by the server after a few
    ms (a flaky cable) unless the client closed it first."""

    def __init__(self) -> None:
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind(("127.0.0.1", 0))
        self.server.listen(64)
        self.server.settimeout(0.05)
        self.port = self.server.getsockname()[1]
        self.accepted = 0
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._loop, daemon=True)
        self._t.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self.server.accept()
            except OSError:
                continue
            self.accepted += 1
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        conn.settimeout(0.002)
        t_end = time.monotonic() + 0.005
        try:
            conn.sendall(b"\xfd" * 32)
            while time.monotonic() < t_end and not self._stop.is_set():
                try:
                    if not conn.recv(65536):
                        break
                except TimeoutError:
                    pass
        except OSError:
            pass
        conn.close()

    def close(self) -> None:
        self._stop.set()
        self._t.join(2)
        self.server.close()


def test_tcp_send_and_recv_from_several_threads_while_the_connection_keeps_dropping(tiny_switch_interval):
    srv = _DroppingServer()
    tr = TcpTransport(parse_connection(f"tcp:127.0.0.1:{srv.port}"))
    tr.retry_s = 0.0

    def breaker() -> None:
        # what another thread does when its send or recv fails: close the socket under the others
        h, gen = tr._current()
        if h is not None:
            tr._broken(gen, "simulated error")
        time.sleep(0.0005)

    try:
        errors = _run_threads([lambda: tr.recv(0.002), lambda: tr.send(b"\x01" * 40), lambda: tr.send(b"\x02" * 40),
                               breaker], DURATION_S)
        assert errors == [], errors
        assert srv.accepted >= 3 and tr.opens >= 3  # it really reconnected, many times
        assert tr.sent > 0 and tr.send_errors > 0
    finally:
        tr.close()
        srv.close()


def test_serial_never_writes_to_a_reused_fd_and_never_raises(tiny_switch_interval):
    io = PtyIO()
    tr = SerialTransport(parse_connection(f"serial:{io.device}:57600"))
    tr.retry_s = 0.0
    stolen: list[bytes] = []

    def breaker() -> None:
        # what the receive thread does on a read error: close the fd (another thread may be using it)
        h, gen = tr._current()
        if h is not None:
            tr._broken(gen, "simulated device error")
        tr.recv(0.0)  # reopens

    def thief() -> None:
        # an unrelated file of the process gets the freed fd number; nothing of ours may land in it
        r, w = os.pipe()
        os.set_blocking(r, False)
        time.sleep(0.0005)
        try:
            stolen.append(os.read(r, 65536))
        except BlockingIOError:
            pass
        os.close(r)
        os.close(w)

    try:
        errors = _run_threads([lambda: tr.send(b"\xfe" * 32), lambda: tr.send(b"\xfe" * 32), breaker, thief,
                               lambda: io.recv()], DURATION_S)
        assert errors == [], errors
        assert tr.opens >= 3 and tr.sent > 0
        assert b"".join(stolen) == b""
    finally:
        tr.close()
        io.close()


def test_a_closed_transport_stays_closed():
    io = PtyIO()
    tr = SerialTransport(parse_connection(f"serial:{io.device}:57600"))
    tr.retry_s = 0.0  # it would reopen at once, if it reopened after close()
    try:
        tr.recv(0.01)
        assert tr.connected and tr.opens == 1
        tr.close()
        for _ in range(3):
            assert tr.recv(0.01) == (None, 0)
        assert not tr.connected and tr.opens == 1 and not tr.send(b"x")
    finally:
        io.close()
