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

import math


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
