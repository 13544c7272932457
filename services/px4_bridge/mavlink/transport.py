"""The byte pipes to the autopilot: UDP (PX4 SITL's API link), TCP and serial (a flight
controller on USB/UART). Each owns its socket or file descriptor; the bridge parses what comes
out with pymavlink's ``parse_buffer``.

Connection strings (pymavlink style):

==============================  =================================================================
``udpin:HOST:PORT``             bind HOST:PORT, reply to whoever sends (PX4 SITL: udpin:127.0.0.1:14540)
``udp:HOST:PORT``               same as udpin (as in pymavlink)
``udpout:HOST:PORT``            send to HOST:PORT from an ephemeral port, receive the answers there
``tcp:HOST:PORT``               TCP client, reconnects by itself
``serial:DEVICE[:BAUD]``        a serial port, e.g. serial:/dev/ttyACM0:921600; reopens by itself
``/dev/ttyACM0[:BAUD]``         the same, short form
==============================  =================================================================
"""

from __future__ import annotations

import errno
import os
import select
import socket
import struct
import threading
import time
from dataclasses import dataclass

SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux; SCM_TIMESTAMPNS has the same value
_TIMESPEC = struct.Struct("@ll")


@dataclass(frozen=True)
class Endpoint:
    kind: str  # "udpin", "udpout", "tcp", "serial"
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 921600

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


def parse_connection(text: str, baud: int | None = None) -> Endpoint:
    """Parse a connection string; ValueError with the reason when it is not one."""
    s = (text or "").strip()
    if not s:
        raise ValueError("empty MAVLink connection string")
    if s.startswith("/dev/") or s.upper().startswith("COM"):
        s = "serial:" + s
    kind, _, rest = s.partition(":")
    kind = kind.lower()
    if kind == "udp":
        kind = "udpin"
    if kind == "serial":
        dev, _, b = rest.partition(":")
        if not dev:
            raise ValueError(f"{text!r}: serial needs a device, e.g. serial:/dev/ttyACM0:921600")
        try:
            rate = int(b) if b else (baud or 921600)
        except ValueError:
            raise ValueError(f"{text!r}: baud rate {b!r} is not an integer") from None
        if rate <= 0:
            raise ValueError(f"{text!r}: baud rate must be positive")
        return Endpoint("serial", device=dev, baud=rate)
    if kind not in ("udpin", "udpout", "tcp"):
        raise ValueError(f"{text!r}: unknown link type {kind!r} (use udpin:, udpout:, tcp: or serial:)")
    host, _, port_s = rest.rpartition(":")
    if not host or not port_s:
        raise ValueError(f"{text!r}: expected {kind}:HOST:PORT")
    try:
        port = int(port_s)
    except ValueError:
        raise ValueError(f"{text!r}: port {port_s!r} is not an integer") from None
    if not 0 <= port <= 65535 or (port == 0 and kind != "udpin"):
        raise ValueError(f"{text!r}: port {port} out of range")
    return Endpoint(kind, host=host, port=port)


class Transport:
    """Interface: ``recv`` returns (data or None, kernel receive time in ns or 0)."""

    endpoint: Endpoint
    is_stream = False
    sent = 0
    send_errors = 0

    def recv(self, timeout_s: float) -> tuple[bytes | None, int]:
        raise NotImplementedError

    def send(self, data: bytes) -> bool:
        raise NotImplementedError

    def close(self) -> None:
        pass

    @property
    def connected(self) -> bool:
        return True

    @property
    def peer(self) -> object:
        return None

    def lock_peer(self) -> None:
        """Pin the autopilot: the sender of the last datagram (called on its heartbeat)."""

    def unpin(self) -> None:
        """Forget the pinned autopilot (its link was lost): the next heartbeat pins again."""

    @property
    def pinned(self) -> object:
        """The autopilot's address once pinned (UDP); None otherwise."""
        return None

    @property
    def foreign(self) -> int:
        """Datagrams dropped because they came from another address than the pinned autopilot."""
        return 0

    # the source of the last such datagram (UDP)
    last_foreign_from: object = None


class UdpTransport(Transport):
    def __init__(self, ep: Endpoint, kernel_timestamps: bool = False, rcvbuf: int = 1 << 20) -> None:
        self.endpoint = ep
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        except OSError:
            pass
        if ep.kind == "udpin":
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.sock.bind((ep.host, ep.port))
            self._remote: tuple[str, int] | None = None
        else:
            self.sock.bind(("0.0.0.0" if ep.host not in ("127.0.0.1", "localhost") else "127.0.0.1", 0))
            self._remote = (socket.gethostbyname(ep.host), ep.port)
        self._last_from: tuple[str, int] | None = None
        # the autopilot's address, learnt from its first heartbeat and kept while its link is up:
        # anything else that sends to our port (a spoofer claiming PX4's ids) is dropped and
        # counted, never parsed or answered; a restarted autopilot is followed once the link is lost
        self._pinned_from: tuple[str, int] | None = None
        self._foreign = 0
        self.last_foreign_from: tuple[str, int] | None = None
        self._timeout: float | None = None
        self.kernel_timestamps = False
        if kernel_timestamps:
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
                self.kernel_timestamps = True
            except OSError:
                pass

    @property
    def local_address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    @property
    def peer(self) -> tuple[str, int] | None:
        return self._remote

    @property
    def pinned(self) -> tuple[str, int] | None:
        return self._pinned_from

    @property
    def foreign(self) -> int:
        return self._foreign

    def lock_peer(self) -> None:
        if self._pinned_from is None and self._last_from is not None:
            self._pinned_from = self._last_from
            if self.endpoint.kind == "udpin":
                self._remote = self._last_from

    def unpin(self) -> None:
        self._pinned_from = None

    def recv(self, timeout_s: float) -> tuple[bytes | None, int]:
        try:
            if timeout_s != self._timeout:
                self.sock.settimeout(timeout_s)
                self._timeout = timeout_s
            if self.kernel_timestamps:
                data, anc, _flags, addr = self.sock.recvmsg(65535, 64)
                kns = 0
                for level, typ, cdata in anc:
                    if level == socket.SOL_SOCKET and typ == SO_TIMESTAMPNS and len(cdata) >= _TIMESPEC.size:
                        sec, nsec = _TIMESPEC.unpack_from(cdata)
                        kns = sec * 1_000_000_000 + nsec
            else:
                data, addr = self.sock.recvfrom(65535)
                kns = 0
        except (TimeoutError, BlockingIOError, InterruptedError):
            return None, 0
        except OSError:
            return None, 0
        if self._pinned_from is not None and addr != self._pinned_from:
            self._foreign += 1
            self.last_foreign_from = addr
            return None, 0
        self._last_from = addr
        if self._remote is None:
            self._remote = addr
        return data, kns

    def send(self, data: bytes) -> bool:
        r = self._remote
        if r is None:
            self.send_errors += 1
            return False
        try:
            self.sock.sendto(data, r)
            self.sent += 1
            return True
        except OSError:
            self.send_errors += 1
            return False

    def close(self) -> None:
        self.sock.close()


class _ReopeningTransport(Transport):
    """Common logic of the stream transports: reopen after an error, at most once a second.

    Thread safety: the receive thread calls ``recv`` while others ``send`` and any of them may find
    the link broken. Every use of the socket or file descriptor (read, write, close, install) holds
    ``_lock`` and first checks that the handle is still the current one (``_gen`` counts opens), so
    no thread ever reads or writes a handle another thread closed (on serial, a closed fd number may
    be reused at once by an unrelated file). Only the waits happen outside the lock (``select``, the
    connect): a wait on a handle closed meanwhile just wakes up and finds it is no longer current.
    Errors never escape: they mark the link broken and it is reopened later. After ``close()`` the
    transport stays closed.
    """

    is_stream = True
    retry_s = 1.0
    _IO_ERRORS = (OSError, ValueError, TypeError, AttributeError)  # closed handle: EBADF, fileno -1, None

    def __init__(self, ep: Endpoint) -> None:
        self.endpoint = ep
        self._lock = threading.Lock()
        self._open_lock = threading.Lock()  # one opener at a time, without holding up senders
        self._handle: object | None = None  # socket or fd, only while open
        self._gen = 0
        self._closed = False
        self._next_try = 0.0
        self.opens = 0
        self.last_error = ""

    @property
    def connected(self) -> bool:
        return self._handle is not None

    def _current(self) -> tuple[object | None, int]:
        with self._lock:
            return self._handle, self._gen

    def _ensure(self) -> tuple[object | None, int]:
        """The open handle and its generation, opening it when due; (None, gen) when not open."""
        h, gen = self._current()
        if h is not None or self._closed:
            return h, gen
        now = time.monotonic()
        if now < self._next_try or not self._open_lock.acquire(blocking=False):
            return None, gen
        try:
            self._next_try = now + self.retry_s
            try:
                new = self._open()
            except self._IO_ERRORS as exc:
                self.last_error = str(exc)
                return None, gen
            with self._lock:
                if self._closed:  # closed while we were connecting
                    self._close_handle(new)
                    return None, self._gen
                self._handle = new
                self._gen += 1
                self.opens += 1
                return new, self._gen
        finally:
            self._open_lock.release()

    def _broken_locked(self, gen: int, exc: BaseException | str) -> None:
        """Mark generation ``gen`` broken (caller holds ``_lock``); a newer one is left alone."""
        if gen != self._gen or self._handle is None:
            return
        self.last_error = str(exc) or type(exc).__name__
        h, self._handle = self._handle, None
        self._close_handle(h)
        self._next_try = time.monotonic() + self.retry_s

    def _broken(self, gen: int, exc: BaseException | str) -> None:
        with self._lock:
            self._broken_locked(gen, exc)

    def _open(self) -> object:
        raise NotImplementedError

    def _close_handle(self, h: object) -> None:
        raise NotImplementedError

    def _wait_readable(self, h: object, timeout_s: float) -> bool:
        r, _, _ = select.select([h], [], [], timeout_s)
        return bool(r)

    def _read(self, h: object) -> bytes:
        raise NotImplementedError

    def _write(self, h: object, data: bytes) -> None:
        raise NotImplementedError

    def recv(self, timeout_s: float) -> tuple[bytes | None, int]:
        h, gen = self._ensure()
        if h is None:
            time.sleep(min(timeout_s, 0.1))
            return None, 0
        try:
            if not self._wait_readable(h, timeout_s):
                return None, 0
        except InterruptedError:
            return None, 0
        except self._IO_ERRORS as exc:  # closed under us by another thread, or the device went away
            self._broken(gen, exc)
            return None, 0
        with self._lock:
            if gen != self._gen or self._handle is None:
                return None, 0  # closed and maybe reopened meanwhile: not ours to read
            try:
                data = self._read(h)
            except (BlockingIOError, InterruptedError, TimeoutError):
                return None, 0
            except self._IO_ERRORS as exc:
                self._broken_locked(gen, exc)
                return None, 0
            if not data:  # readable but empty: the peer closed, or the device went away
                self._broken_locked(gen, "connection closed by peer" if self.endpoint.kind == "tcp"
                                    else "device closed")
                return None, 0
        return data, 0

    def send(self, data: bytes) -> bool:
        with self._lock:
            h = self._handle
            if h is None:
                self.send_errors += 1
                return False
            try:
                self._write(h, data)
            except self._IO_ERRORS as exc:
                self.send_errors += 1
                if not (isinstance(exc, OSError) and exc.errno == errno.EAGAIN):
                    self._broken_locked(self._gen, exc)
                return False
            self.sent += 1
            return True

    def close(self) -> None:
        with self._lock:
            self._closed = True
            h, self._handle = self._handle, None
            if h is not None:
                self._close_handle(h)


class TcpTransport(_ReopeningTransport):
    send_timeout_s = 0.5  # a full socket buffer for this long: the link is broken

    @property
    def sock(self) -> socket.socket | None:
        return self._handle  # type: ignore[return-value]

    def _open(self) -> socket.socket:
        s = socket.create_connection((self.endpoint.host, self.endpoint.port), timeout=1.0)
        try:
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            s.settimeout(self.send_timeout_s)  # never changed afterwards: recv waits in select
        except OSError:
            s.close()
            raise
        return s

    def _close_handle(self, h: object) -> None:
        try:
            h.close()  # type: ignore[attr-defined]
        except OSError:
            pass

    def _read(self, h: object) -> bytes:
        return h.recv(65536)  # type: ignore[attr-defined]

    def _write(self, h: object, data: bytes) -> None:
        h.sendall(data)  # type: ignore[attr-defined]


class SerialTransport(_ReopeningTransport):
    """A serial port in raw mode via termios (no pyserial needed)."""

    @property
    def fd(self) -> int | None:
        return self._handle  # type: ignore[return-value]

    def _open(self) -> int:
        import termios

        speed = getattr(termios, f"B{self.endpoint.baud}", None)
        if speed is None:
            raise OSError(errno.EINVAL, f"baud rate {self.endpoint.baud} not supported by termios")
        fd = os.open(self.endpoint.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            attrs = termios.tcgetattr(fd)
            iflag, oflag, cflag, lflag = 0, 0, attrs[2], 0
            cflag &= ~(termios.CSIZE | termios.PARENB | termios.CSTOPB | getattr(termios, "CRTSCTS", 0))
            cflag |= termios.CS8 | termios.CREAD | termios.CLOCAL
            cc = attrs[6]
            cc[termios.VMIN] = 0
            cc[termios.VTIME] = 0
            termios.tcsetattr(fd, termios.TCSANOW, [iflag, oflag, cflag, lflag, speed, speed, cc])
            termios.tcflush(fd, termios.TCIOFLUSH)
        except Exception:
            os.close(fd)
            raise
        return fd

    def _close_handle(self, h: object) -> None:
        try:
            os.close(h)  # type: ignore[arg-type]
        except OSError:
            pass

    def _read(self, h: object) -> bytes:
        return os.read(h, 65536)  # type: ignore[arg-type]

    def _write(self, h: object, data: bytes) -> None:
        view = memoryview(data)
        deadline = time.monotonic() + 0.05
        while view:
            try:
                n = os.write(h, view)  # type: ignore[arg-type]
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise OSError(errno.EAGAIN, "serial output buffer full") from None
                select.select([], [h], [], 0.01)
                continue
            view = view[n:]


def open_transport(ep: Endpoint, kernel_timestamps: bool = False) -> Transport:
    if ep.kind in ("udpin", "udpout"):
        return UdpTransport(ep, kernel_timestamps=kernel_timestamps)
    if ep.kind == "tcp":
        return TcpTransport(ep)
    if ep.kind == "serial":
        return SerialTransport(ep)
    raise ValueError(f"unknown link type {ep.kind}")
