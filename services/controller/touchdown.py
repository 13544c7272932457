"""Ground contact during the controller's own landing (pure, no I/O).

Not from the height estimate alone, which may be off by the estimator's error or an uneven
ground, but from what the vehicle does:

- PX4 says it landed (its land detector, EXTENDED_SYS_STATE) and the vertical speed is small; or
- low (below ``slow_height_m``), no vertical motion (``|vz| < still_vz_m_s``) although the cascade
  has taken the thrust at least ``contact_thrust_margin`` below hover, for ``still_s``. In free air
  that thrust would make the vehicle descend faster; standing still, the ground holds it.

The verdict carries the touchdown speed: the fastest estimated descent in the second before the
contact began (what hit the ground), for the mission result.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True)
class Touchdown:
    how: str  # why it counts as contact, for the log
    vz_ned_m_s: float  # peak descent speed in the last second before the contact


class TouchdownDetector:
    def __init__(self, slow_height_m: float, still_vz_m_s: float, still_s: float, contact_thrust_margin: float,
                 touchdown_vz_m_s: float) -> None:
        self.slow_height_m = slow_height_m
        self.still_vz_m_s = still_vz_m_s
        self.still_s = still_s
        self.contact_thrust_margin = contact_thrust_margin
        self.touchdown_vz_m_s = touchdown_vz_m_s
        self._still_since: float | None = None
        self._vz: deque[tuple[float, float]] = deque(maxlen=2500)  # 10 s at 250 Hz

    def reset(self) -> None:
        """A new descent (the landing starts, or a contact turned out to be none)."""
        self._still_since = None

    def update(self, now: float, vz_ned_m_s: float, height_m: float, thrust: float, hover_thrust: float,
               px4_on_ground: bool) -> Touchdown | None:
        """One estimate during the descent; the touchdown once there is one."""
        vz = vz_ned_m_s
        self._vz.append((now, vz))
        pushing = math.isfinite(thrust) and thrust <= hover_thrust - self.contact_thrust_margin
        if height_m < self.slow_height_m and abs(vz) < self.still_vz_m_s and pushing:
            self._still_since = self._still_since if self._still_since is not None else now
        else:
            self._still_since = None
        still_for = now - self._still_since if self._still_since is not None else -math.inf
        if px4_on_ground and abs(vz) < self.touchdown_vz_m_s:
            how = "PX4 reports landed"
        elif still_for >= self.still_s:
            how = f"no vertical motion for {self.still_s:g} s at thrust {thrust:.2f}, below hover {hover_thrust:.2f}"
        else:
            return None
        contact = self._still_since if self._still_since is not None else now
        return Touchdown(how, max((v for (t, v) in self._vz if t >= contact - 1.0), default=vz))
