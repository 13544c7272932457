"""What the sequencer knows of its inputs, and how fresh it is (pure: no I/O, ``now`` is an argument).

- The latest vehicle status, estimate and local position, each with its local receive time
  (staleness between processes is judged by our clock, never by the sender's), PX4's heading
  and status texts, when PX4's last heartbeat reached the bridge, and when the estimator last
  reset its altimeter.
- A sample whose ``t_us`` is not newer than the last one is dropped and counted: no setpoint is
  computed from an old sample, and an old sample does not make the input fresh. Before the
  stream, an estimate whose time went back by more than a second is PX4 rebooting
  (:func:`services.px4.clock.clock_went_back`): it starts the estimates afresh.
- The control law's ``dt`` (:func:`sample_dt_s`).
- What is wrong with them: the link (:meth:`Inputs.link_problem`) and the estimate
  (:meth:`Inputs.estimate_problem`: none yet, stale, non-finite, not initialised, unhealthy).
- Holes in the estimates ridden through (how many, the longest), and the controller's own stalls
  (SIGSTOP, a starved CPU): the inputs did not age while the process was stopped, so their ages
  count from before the stall again.
"""

from __future__ import annotations

import math
from collections import deque

from schemas.enums import LandedState
from schemas.messages import EstimatorState, LocalPosition, VehicleStatus
from services.px4.clock import clock_went_back

MAX_DT_S = 0.1  # a longer step is no step of the law: dt 0 neither integrates nor differentiates


def sample_dt_s(t_us: int, prev_t_us: int | None, recv_dt_s: float) -> float:
    """The law's time step: by the samples' times when newer and less than ``MAX_DT_S`` apart,
    else by their receive times (same limit), else 0."""
    if prev_t_us is not None and t_us > prev_t_us:
        dt = (t_us - prev_t_us) * 1e-6
        if dt < MAX_DT_S:
            return dt
    if math.isfinite(recv_dt_s) and 0 < recv_dt_s < MAX_DT_S:
        return recv_dt_s
    return 0.0


def _finite(*vals: float) -> bool:
    return all(math.isfinite(v) for v in vals)


class Inputs:
    def __init__(self, estimate_timeout_s: float, status_timeout_s: float, heartbeat_period_s: float) -> None:
        self.estimate_timeout_s = estimate_timeout_s
        self.status_timeout_s = status_timeout_s
        self.heartbeat_period_s = heartbeat_period_s
        self.status: VehicleStatus | None = None
        self.status_t = -math.inf
        self.est: EstimatorState | None = None
        self.est_t = -math.inf
        self.est_problem = "no estimate yet from the estimator"  # of the last estimate, whatever its age
        self.lp: LocalPosition | None = None
        self.lp_t = -math.inf
        self.px4_yaw: float | None = None
        self.texts: deque[tuple[float, str]] = deque(maxlen=32)  # (our time, PX4's status text)
        self.hb_t: float | None = None  # when PX4's last heartbeat reached the bridge (our clock)
        self.alt_reset_t = -math.inf  # when the estimator's count of altimeter resets last changed
        self.estimates_dropped = 0  # not newer (t_us) than the previous one
        self.positions_dropped = 0  # the same for PX4's local position
        self.hole_since: float | None = None  # riding through a hole that began then (the last estimate)
        self.ride_throughs = 0
        self.longest_hole_s = 0.0
        self.own_stalls = 0  # times this process did not run for a while
        self.longest_own_stall_s = 0.0
        self._alt_resets: int | None = None  # the estimator's count, last seen
        self._est_prev_t_us: int | None = None
        self._est_prev_rx = -math.inf
        self._lp_prev_t_us: int | None = None
        self._landed_armed_since: float | None = None  # statuses while armed say "on the ground" since

    # --- the vehicle --------------------------------------------------------------------------

    def on_status(self, status: VehicleStatus, now: float) -> None:
        self.status, self.status_t = status, now
        age = status.link.last_heartbeat_age_s
        if math.isfinite(age) and 0.0 <= age < 5.0:
            self.hb_t = now - age
        if status.armed:
            if status.landed_state != LandedState.ON_GROUND:
                self._landed_armed_since = None
            elif self._landed_armed_since is None:
                self._landed_armed_since = now

    def on_text(self, text: str, now: float) -> None:
        self.texts.append((now, text))

    def on_px4_yaw(self, yaw_rad: float) -> None:
        if math.isfinite(yaw_rad):
            self.px4_yaw = yaw_rad

    def texts_about(self, command: str, sent_t: float) -> list[str]:
        """PX4's texts that may say why ``command`` (sent at ``sent_t``) was refused."""
        texts = [t for (tt, t) in self.texts if tt >= sent_t - 0.2]
        if command == "arm":
            # PX4 names the failing check once, when it starts failing ("Preflight Fail: ..."),
            # and at the refusal only says "Resolve system health failures first"
            texts = [t for (tt, t) in self.texts
                     if sent_t - 30.0 <= tt < sent_t - 0.2 and "preflight fail" in t.lower()][-1:] + texts
        return texts

    def landed_while_armed(self) -> bool:
        """PX4 said "on the ground" while the vehicle was still armed, for longer than a heartbeat
        period: the armed bit travels in the 1 Hz HEARTBEAT, the landed state in the 5 Hz
        EXTENDED_SYS_STATE, so right after a disarm in the air a status can still say armed and
        already say landed (PX4 reports landed whenever disarmed)."""
        t = self._landed_armed_since
        return t is not None and self.status_t - t > 1.2 * self.heartbeat_period_s

    def link_problem(self, now: float) -> str:
        if self.status is None:
            return "waiting for the bridge's vehicle status"
        age = now - self.status_t
        if age > self.status_timeout_s:
            return f"no vehicle status from the bridge for {age:.1f} s"
        if not self.status.link_up:
            return "the bridge reports the MAVLink link to PX4 down"
        return ""

    # --- the estimate -------------------------------------------------------------------------

    def drop_if_old(self, est: EstimatorState, reboot_possible: bool) -> bool:
        """True (counted) when ``est`` is not newer than the last one (reordered or repeated).
        ``reboot_possible`` (before the stream): a jump back of more than a second is PX4's boot
        clock restarting, not an old sample: the estimates start over from it."""
        prev = self._est_prev_t_us
        if prev is None or est.t_us > prev:
            return False
        if reboot_possible and clock_went_back(prev, est.t_us):
            self._est_prev_t_us = None
            return False
        self.estimates_dropped += 1
        return True

    def take_estimate(self, est: EstimatorState, now: float) -> tuple[float, float | None] | None:
        """A new estimate (not old: :meth:`drop_if_old`). None when its values are not finite (it
        is not taken); else the law's dt and, when it ends a hole ridden through, the hole's length (s)."""
        if not _finite(est.roll_rad, est.pitch_rad, est.z_ned_m, est.vz_ned_m_s):
            self.est_problem = "estimate has non-finite values"
            return None
        h = est.health
        why = f": {h.reason}" if h.reason else ""
        if not h.initialised:
            self.est_problem = "estimator not initialised" + why
        elif not h.healthy:
            self.est_problem = "estimator unhealthy" + why
        else:
            self.est_problem = ""
        dt = sample_dt_s(est.t_us, self._est_prev_t_us, now - self._est_prev_rx)
        self._est_prev_t_us, self._est_prev_rx = est.t_us, now
        hole_s = None
        if self.hole_since is not None:
            hole_s = now - self.hole_since
            self.longest_hole_s = max(self.longest_hole_s, hole_s)
            self.hole_since = None
        if self._alt_resets is not None and h.alt_resets != self._alt_resets:
            self.alt_reset_t = now
        self._alt_resets = h.alt_resets
        self.est, self.est_t = est, now
        return dt, hole_s

    def estimate_problem(self, now: float) -> str:
        if self.est is None:
            return self.est_problem or "no estimate yet from the estimator"
        age = now - self.est_t
        if age > self.estimate_timeout_s:
            return f"estimate stale: last one {age * 1000:.0f} ms ago (limit {self.estimate_timeout_s * 1000:.0f} ms)"
        return self.est_problem

    def px4_uptime_s(self, now: float) -> float:
        """How long PX4 has been up, from the estimate's ``t_us`` (PX4's boot clock)."""
        assert self.est is not None
        return self.est.t_us * 1e-6 + (now - self.est_t)

    def begin_hole(self) -> bool:
        """Riding through a hole in the estimates (since the last one): True when it is a new hole."""
        if self.hole_since is not None:
            return False
        self.hole_since = self.est_t
        self.ride_throughs += 1
        return True

    # --- PX4's local position -----------------------------------------------------------------

    def take_local_position(self, lp: LocalPosition, now: float, with_z: bool) -> float | None:
        """A local position: its dt (as the estimate's), or None when it is not valid (x, y and
        their speeds, and z and vz if ``with_z``: then there is no local position) or not newer
        than the last one (dropped, counted: never hold on an old sample)."""
        vals = (lp.x_ned_m, lp.y_ned_m, lp.vx_ned_m_s, lp.vy_ned_m_s)
        if with_z:
            vals += (lp.z_ned_m, lp.vz_ned_m_s)
        if not (lp.xy_valid and lp.v_xy_valid and _finite(*vals)):
            self.lp = None
            return None
        if self._lp_prev_t_us is not None and lp.t_us <= self._lp_prev_t_us:
            self.positions_dropped += 1
            return None
        dt = sample_dt_s(lp.t_us, self._lp_prev_t_us, now - self.lp_t)
        self._lp_prev_t_us = lp.t_us
        self.lp, self.lp_t = lp, now
        return dt

    def lp_fresh(self, now: float, timeout_s: float) -> bool:
        return self.lp is not None and now - self.lp_t <= timeout_s

    # --- our own stalls -----------------------------------------------------------------------

    def resumed_after_stall(self, stalled_s: float) -> bool:
        """This process did not run for ``stalled_s``: the inputs' ages count from before the stall
        again (what the others really missed still shows). False for no stall at all."""
        if stalled_s <= 0 or not math.isfinite(stalled_s):
            return False
        self.own_stalls += 1
        self.longest_own_stall_s = max(self.longest_own_stall_s, stalled_s)
        self.est_t += stalled_s
        self.lp_t += stalled_s
        self.status_t += stalled_s
        if self.hole_since is not None:
            self.hole_since += stalled_s
        return True
