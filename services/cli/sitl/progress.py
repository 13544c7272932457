"""What ``flightstack sitl`` prints while a flight runs: each phase change and PX4 text as it
happens, one progress line a second (mode, phase, setpoint, thrust, estimated and true height),
and a tee of the services' log lines to the terminal (``--verbose``)."""

from __future__ import annotations

import math
import threading
import time

from schemas.messages import ControllerStatus, EstimatorState, GroundTruth, VehicleStatus


class Progress:
    """Keeps the latest status of each kind and prints one line a second, plus events."""

    def __init__(self, out) -> None:
        self.out = out
        self.latest: dict[str, object] = {}
        self.t0 = time.monotonic()
        self._phase = ""
        self._lock = threading.Lock()

    def on(self, kind: str):
        def cb(msg) -> None:
            with self._lock:
                self.latest[kind] = msg
            if kind == "controller" and msg.phase != self._phase:
                self._phase = msg.phase
                self.event(f"phase {msg.phase}" + (f": {msg.reason}" if msg.reason else ""))
            elif kind == "text":
                self.event(f"PX4: {msg.text}")

        return cb

    def event(self, text: str) -> None:
        self.out.write(f"[{time.monotonic() - self.t0:6.1f} s] {text}\n")
        self.out.flush()

    def line(self) -> str:
        with self._lock:
            v: VehicleStatus | None = self.latest.get("vehicle")  # type: ignore[assignment]
            c: ControllerStatus | None = self.latest.get("controller")  # type: ignore[assignment]
            e: EstimatorState | None = self.latest.get("estimate")  # type: ignore[assignment]
            g: GroundTruth | None = self.latest.get("truth")  # type: ignore[assignment]
        parts = [f"[{time.monotonic() - self.t0:6.1f} s]"]
        parts.append(f"mode {v.nav_state_name}{' ARMED' if v.armed else ''}" if v else "mode ?")
        if c:
            step = f" / {c.mission_step_name}" if c.mission_step_name else ""
            parts.append(f"phase {c.phase}{step}")
            if math.isfinite(c.z_setpoint_ned_m):
                parts.append(f"setpoint {-c.z_setpoint_ned_m:5.2f} m")
            if math.isfinite(c.thrust):
                parts.append(f"thrust {c.thrust:4.2f}")
        if e:
            parts.append(f"alt(est) {-e.z_ned_m:5.2f} m")
        if g:
            parts.append(f"alt(true) {-g.position_ned_m[2]:5.2f} m")
        return "  ".join(parts)


class Tee:
    def __init__(self, *streams) -> None:
        self.streams = streams

    def write(self, s: str) -> None:
        for st in self.streams:
            st.write(s)

    def flush(self) -> None:
        for st in self.streams:
            st.flush()

    def isatty(self) -> bool:
        return False
