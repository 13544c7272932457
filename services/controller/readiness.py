"""Whether PX4 is ready for the stream that leads to OFFBOARD and arming (pure: no I/O, ``now``
is an argument).

The estimate being fresh and healthy is the sequencer's first condition; this holds the stream
back a little longer, saying why:

- PX4's pre-arm checks not passing yet (SYS_STATUS' PREARM_CHECK bit, ``VehicleStatus.
  prearm_ok``), for at most ``prearm_wait_max_s``: then the controller asks anyway, so that PX4's
  refusal tells the user what is wrong;
- an autopilot that does not report them: PX4 up less than ``min_px4_uptime_s`` (it refuses
  arming its first seconds: heading estimate not stable);
- ``heartbeat_lead_s`` > 0: the stream timed so that OFFBOARD is requested that long before PX4's
  next heartbeat (for a bridge that confirms modes on heartbeats only).
"""

from __future__ import annotations

import math

from schemas.messages import VehicleStatus
from services.controller.sequencer_config import SequencerConfig


class Readiness:
    def __init__(self, cfg: SequencerConfig) -> None:
        self.cfg = cfg
        self._prearm_wait_t: float | None = None  # since when PX4 has reported pre-arm checks failing

    def not_ready(self, now: float, status: VehicleStatus | None, px4_uptime_s: float,
                  heartbeat_t: float | None) -> tuple[str, str] | None:
        """None when ready; else (kind, why) ("prearm", "boot", "heartbeat")."""
        cfg = self.cfg
        prearm = status.prearm_ok if status is not None else None
        if prearm is False and status.nav_state_name != "OFFBOARD":
            # SYS_STATUS' MAV_SYS_STATUS_PREARM_CHECK: PX4 would refuse to arm now. (In OFFBOARD
            # it is False until our stream gives the offboard signal, so it cannot gate that.)
            if self._prearm_wait_t is None:
                self._prearm_wait_t = now
            if now - self._prearm_wait_t < cfg.prearm_wait_max_s:
                return "prearm", "waiting for PX4's pre-arm checks to pass (SYS_STATUS: not ready to arm)"
        else:
            self._prearm_wait_t = None
        if prearm is None and cfg.min_px4_uptime_s > 0 and px4_uptime_s < cfg.min_px4_uptime_s:
            return "boot", (f"waiting for PX4 to finish booting (up {px4_uptime_s:.1f} s; PX4 refuses arming for "
                            f"about its first {cfg.min_px4_uptime_s:g} s: heading estimate not stable)")
        hb = heartbeat_t
        if cfg.heartbeat_lead_s > 0 and hb is not None and now - hb < 3 * cfg.heartbeat_period_s:
            period = cfg.heartbeat_period_s
            n = math.ceil((now + cfg.stream_s + cfg.heartbeat_lead_s - hb) / period)
            start = hb + n * period - cfg.heartbeat_lead_s - cfg.stream_s
            if start - now > cfg.idle_period_s:
                return "heartbeat", (f"timing the stream so that OFFBOARD is requested {cfg.heartbeat_lead_s:g} s "
                                     "before PX4's next heartbeat (it confirms the mode)")
        return None
