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
        """Keep replying to the sender of the last datagram (UDP in only)."""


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

    def lock_peer(self) -> None:
        if self.endpoint.kind == "udpin" and self._last_from is not None:
            self._remote = self._last_from

    def recv(self, timeout_s: float) -> tuple[bytes | None, int]:
        if timeout_s != self._timeout:
            self.sock.settimeout(timeout_s)
            self._timeout = timeout_s
        try:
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
    """Common logic of the stream transports: reopen after an error, at most once a second."""

    is_stream = True
    retry_s = 1.0

    def __init__(self, ep: Endpoint) -> None:
        self.endpoint = ep
        self._fd_ok = False
        self._next_try = 0.0
        self.opens = 0
        self.last_error = ""

    @property
    def connected(self) -> bool:
        return self._fd_ok

    def _ensure(self) -> bool:
        if self._fd_ok:
            return True
        now = time.monotonic()
        if now < self._next_try:
            return False
        self._next_try = now + self.retry_s
        try:
            self._open()
        except OSError as exc:
            self.last_error = str(exc)
            return False
        self._fd_ok = True
        self.opens += 1
        return True

    def _broken(self, exc: BaseException | str) -> None:
        self.last_error = str(exc)
        self._fd_ok = False
        self._close_fd()
        self._next_try = time.monotonic() + self.retry_s

    def _open(self) -> None:
        raise NotImplementedError

    def _close_fd(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        self._fd_ok = False
        self._close_fd()


class TcpTransport(_ReopeningTransport):
    def __init__(self, ep: Endpoint) -> None:
        super().__init__(ep)
        self.sock: socket.socket | None = None

    def _open(self) -> None:
        s = socket.create_connection((self.endpoint.host, self.endpoint.port), timeout=1.0)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock = s

    def _close_fd(self) -> None:
        if self.sock is not None:
            try:
                self.sock.close()
            except OSError:
                pass
            self.sock = None

    def recv(self, timeout_s: float) -> tuple[bytes | None, int]:
        if not self._ensure():
            time.sleep(min(timeout_s, 0.1))
            return None, 0
        try:
            self.sock.settimeout(timeout_s)
            data = self.sock.recv(65536)
        except (TimeoutError, BlockingIOError, InterruptedError):
            return None, 0
        except OSError as exc:
            self._broken(exc)
            return None, 0
        if not data:
            self._broken("connection closed by peer")
            return None, 0
        return data, 0

    def send(self, data: bytes) -> bool:
        if not self._fd_ok or self.sock is None:
            self.send_errors += 1
            return False
        try:
            self.sock.sendall(data)
            self.sent += 1
            return True
        except OSError as exc:
            self.send_errors += 1
            self._broken(exc)
            return False


class SerialTransport(_ReopeningTransport):
    """A serial port in raw mode via termios (no pyserial needed)."""

    def __init__(self, ep: Endpoint) -> None:
        super().__init__(ep)
        self.fd: int | None = None

    def _open(self) -> None:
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
        self.fd = fd

    def _close_fd(self) -> None:
        if self.fd is not None:
            try:
                os.close(self.fd)
            except OSError:
                pass
            self.fd = None

    def recv(self, timeout_s: float) -> tuple[bytes | None, int]:
        if not self._ensure():
            time.sleep(min(timeout_s, 0.1))
            return None, 0
        try:
            r, _, _ = select.select([self.fd], [], [], timeout_s)
            if not r:
                return None, 0
            data = os.read(self.fd, 65536)
        except (BlockingIOError, InterruptedError):
            return None, 0
        except OSError as exc:
            self._broken(exc)
            return None, 0
        if not data:  # readable but empty: the device went away
            self._broken("device closed")
            return None, 0
        return data, 0

    def send(self, data: bytes) -> bool:
        if not self._fd_ok or self.fd is None:
            self.send_errors += 1
            return False
        try:
            view = memoryview(data)
            deadline = time.monotonic() + 0.05
            while view:
                try:
                    n = os.write(self.fd, view)
                except BlockingIOError:
                    if time.monotonic() > deadline:
                        raise OSError(errno.EAGAIN, "serial output buffer full") from None
                    select.select([], [self.fd], [], 0.01)
                    continue
                view = view[n:]
            self.sent += 1
            return True
        except OSError as exc:
            self.send_errors += 1
            if exc.errno != errno.EAGAIN:
                self._broken(exc)
            return False


def open_transport(ep: Endpoint, kernel_timestamps: bool = False) -> Transport:
    if ep.kind in ("udpin", "udpout"):
        return UdpTransport(ep, kernel_timestamps=kernel_timestamps)
    if ep.kind == "tcp":
        return TcpTransport(ep)
    if ep.kind == "serial":
        return SerialTransport(ep)
    raise ValueError(f"unknown link type {ep.kind}")
