"""Which of two MAVLink streams of one quantity the bridge publishes (pure, no I/O).

PX4 may stream a quantity twice (the barometric altitude in HIGHRES_IMU and in ALTITUDE; the
attitude in ATTITUDE_QUATERNION and in ATTITUDE) or only one of them, depending on its version and
its stream configuration. Publishing both would interleave two samplings of one key, so the
preferred stream is published while it is heard and the fallback only once the preferred one has
been silent for a while: longer than a few of its sample periods, short enough that the key keeps
flowing when PX4 stops sending it.
"""

from __future__ import annotations

import math

# HIGHRES_IMU's pressure altitude comes with every IMU sample (>= 50 Hz); ALTITUDE at 20 Hz
BARO_FALLBACK_AFTER_S = 1.0
# ATTITUDE_QUATERNION at 50 Hz by the bridge's request; ATTITUDE is PX4's default stream
ATTITUDE_FALLBACK_AFTER_S = 0.5


class PreferredSource:
    """``mode``: "auto" (the preferred stream, the fallback while it is silent), "preferred" or
    "fallback" (only that one)."""

    def __init__(self, fallback_after_s: float, mode: str = "auto") -> None:
        if mode not in ("auto", "preferred", "fallback"):
            raise ValueError(f"source mode {mode!r} is not auto, preferred or fallback")
        self.fallback_after_s = fallback_after_s
        self.mode = mode
        self._last_preferred_s = -math.inf

    @property
    def preferred_wanted(self) -> bool:
        return self.mode != "fallback"

    def take_preferred(self, now_s: float) -> bool:
        """A good sample of the preferred stream arrived: publish it? (a bad one is no sign of life)"""
        if self.mode == "fallback":
            return False
        self._last_preferred_s = now_s
        return True

    def take_fallback(self, now_s: float) -> bool:
        """A sample of the fallback stream arrived: publish it?"""
        if self.mode == "preferred":
            return False
        return self.mode == "fallback" or now_s - self._last_preferred_s > self.fallback_after_s
