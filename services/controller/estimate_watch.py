"""Is our estimate still the vehicle's? (pure: no I/O, no clock; time comes in as an argument)

PX4's own attitude (EKF2's, ``px4/attitude``) is an independent opinion the controller already
receives: it is never flown on, but while our cascade flies on our estimate, our roll or pitch
differing from PX4's by more than ``limit_rad`` for ``window_s`` on end means one of the two has
lost the vehicle. EKF2 on SIH errs by 1-3 deg (8 deg at most in the sim's 5 m/s wind) and ours by
less, so a gap of 15 deg is no noise: we stop flying on ours (FAILSAFE: PX4 lands on its own
estimate) rather than fly a vehicle whose attitude we no longer know. The two are compared by
local receive time; PX4's is used only while fresh (``max_age_s``).
"""

from __future__ import annotations

import bisect
import math
from collections import deque


class AttitudeCrossCheck:
    def __init__(self, limit_rad: float, window_s: float, max_age_s: float = 0.5) -> None:
        self.limit_rad = limit_rad
        self.window_s = window_s
        self.max_age_s = max_age_s
        self._px4: tuple[float, float, float] | None = None  # (now, roll, pitch)
        self._since: float | None = None  # disagreeing since
        self.worst_rad = 0.0  # the largest gap seen (counter)

    def px4(self, now: float, roll_rad: float, pitch_rad: float) -> None:
        """PX4's attitude, as it arrives (a non-finite one is ignored)."""
        if math.isfinite(roll_rad) and math.isfinite(pitch_rad):
            self._px4 = (now, roll_rad, pitch_rad)

    def reset(self) -> None:
        self._since = None

    def step(self, now: float, roll_rad: float, pitch_rad: float) -> str:
        """Our estimate's attitude now: why it is no longer to be flown on ("" while it is)."""
        p = self._px4
        if p is None or now - p[0] > self.max_age_s or not (math.isfinite(roll_rad) and math.isfinite(pitch_rad)):
            self._since = None
            return ""
        gap = max(abs(roll_rad - p[1]), abs(pitch_rad - p[2]))
        self.worst_rad = max(self.worst_rad, gap)
        if gap <= self.limit_rad:
            self._since = None
            return ""
        if self._since is None:
            self._since = now
        if now - self._since < self.window_s:
            return ""
        return (f"our attitude estimate (roll {math.degrees(roll_rad):.0f}, pitch {math.degrees(pitch_rad):.0f} deg) "
                f"differs from PX4's (roll {math.degrees(p[1]):.0f}, pitch {math.degrees(p[2]):.0f} deg) by more "
                f"than {math.degrees(self.limit_rad):.0f} deg for {now - self._since:.1f} s")


class Px4TiltOffset:
    """PX4 flies *its* attitude estimate to our setpoint: the vehicle's true tilt is our setpoint
    plus EKF2's error, a slow wander of 0.5-1.3 deg on SIH (a push of 0.1-0.2 m/s^2 the position
    loop can only chase). Our estimate errs less (0.3-0.5 deg), so PX4's attitude minus ours, at
    the same instant (PX4's time stamps: ``t_us`` of both) and low-passed over ``tau_s``, is
    EKF2's error as far as we can tell; added to the setpoint, PX4 flies the tilt we meant. Bounded
    by ``max_rad``: a larger gap is no small wander (the cross-check above judges those)."""

    def __init__(self, tau_s: float = 0.5, max_rad: float = 0.05, history_s: float = 0.5) -> None:
        self.tau_s = tau_s
        self.max_rad = max_rad
        self.history_us = int(history_s * 1e6)
        self._ours: deque[tuple[int, float, float]] = deque()  # (t_us, roll, pitch), oldest first
        self._last_us: int | None = None
        self.roll_rad = 0.0
        self.pitch_rad = 0.0

    def reset(self) -> None:
        self._ours.clear()
        self._last_us = None
        self.roll_rad = self.pitch_rad = 0.0

    def ours(self, t_us: int, roll_rad: float, pitch_rad: float) -> None:
        """Our estimate's attitude at PX4 time ``t_us``."""
        h = self._ours
        if h and t_us <= h[-1][0]:
            if t_us < h[-1][0] - self.history_us:  # PX4's clock went back (a reboot): start again
                self.reset()
            else:
                return
        if math.isfinite(roll_rad) and math.isfinite(pitch_rad):
            h.append((t_us, roll_rad, pitch_rad))
            while h and h[0][0] < t_us - self.history_us:
                h.popleft()

    def px4(self, t_us: int, roll_rad: float, pitch_rad: float) -> None:
        """PX4's attitude at its time ``t_us``: compared with ours at that instant (nearest sample
        within 20 ms), the offset low-passed."""
        h = self._ours
        if not h or not (math.isfinite(roll_rad) and math.isfinite(pitch_rad)):
            return
        i = bisect.bisect_left(h, (t_us,))
        near = min((h[j] for j in (i - 1, i) if 0 <= j < len(h)), key=lambda s: abs(s[0] - t_us))
        if abs(near[0] - t_us) > 20_000:
            return
        dt = 0.0 if self._last_us is None else max(0.0, (t_us - self._last_us) / 1e6)
        self._last_us = t_us
        a = 1.0 if dt == 0.0 and self.roll_rad == 0.0 and self.pitch_rad == 0.0 else min(1.0, dt / self.tau_s)
        lim = self.max_rad
        self.roll_rad = max(-lim, min(lim, self.roll_rad + a * ((roll_rad - near[1]) - self.roll_rad)))
        self.pitch_rad = max(-lim, min(lim, self.pitch_rad + a * ((pitch_rad - near[2]) - self.pitch_rad)))
