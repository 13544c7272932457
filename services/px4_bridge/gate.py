"""The setpoint safety gate: the last check before anything reaches the vehicle. Pure; the
host clock comes in as ``now_us``.

Every inbound setpoint is checked, in this order, and a refused one is counted under exactly one
reason:

- ``non_finite``: any NaN/inf in a field that will be sent;
- ``quaternion_norm``: | 1 - |q| | beyond the tolerance (within it, q is normalised and sent);
- ``thrust_missing`` / ``thrust_ambiguous``: neither or both of ``thrust`` and ``thrust_body``;
- ``thrust_range``: ``thrust`` outside [0, 1]; ``thrust_body_range``: ``|thrust_body|`` above 1 (the
  vector is normalised thrust, so no component and no magnitude can exceed full thrust);
  ``thrust_body_direction``: ``thrust_body[2]`` positive, i.e. pushing the vehicle down (upward thrust
  is negative z in body FRD; a multirotor's rotors cannot push the other way);
- ``body_rates_range``, ``position_range``, ``velocity_range``, ``yaw_range``: beyond sane limits;
- ``stale``: older than the deadline (or without a timestamp); ``future``: ahead of the host clock
  by more than the allowed skew;
- ``duplicate``: not newer than the last setpoint of its kind from the same source already sent
  (each setpoint is sent at most once, and never an older one after a newer). Each source's
  stream is judged on its own: one source's timestamps (a stream stamped ahead of the clock, say)
  never make another's look old. When the host clock steps back, the
  last sent time is ahead of the clock; once it is further ahead than the allowed future skew it is
  forgotten (``clock_resets`` counts this), so the stream resumes at once instead of being refused
  as "duplicate" for as long as the step. Nothing old can slip through: a setpoint stamped before
  the step is now "future", and one stamped after it is checked against the new reference;
- ``other_source``: another source holds the vehicle. One source at a time flies it: the holder
  is the source whose setpoint was forwarded last, and another one takes over only once the holder
  has had nothing forwarded for ``handover_s``. A second controller started by mistake is refused
  (and sees it in the vehicle status) instead of interleaving its setpoints with the first's;
- ``link_down``: no autopilot to send to.

Every source (the ``source`` a setpoint names; the mesh's access control decides who may publish
setpoints at all) is reported with its counts and how old its setpoints arrive
(:meth:`SetpointGate.source_stats`), so the controller can see that its own setpoints are refused
and fail safe, and a clock offset between two hosts is measured rather than trusted.

The gate never produces a setpoint of its own: nothing here repeats an old one, so if the
controller stops, PX4's offboard-loss failsafe fires as it must.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from schemas.messages import AttitudeSetpoint, PositionSetpoint, SetpointSourceStats

REASONS = (
    "malformed", "non_finite", "quaternion_norm", "thrust_missing", "thrust_ambiguous", "thrust_range",
    "thrust_body_range", "thrust_body_direction", "body_rates_range", "position_range", "velocity_range",
    "yaw_range", "stale", "future", "duplicate", "other_source", "link_down",
)
_RECENT = 256  # stamps of the last setpoints sent, per kind: never the same one twice, even across a clock step
_MAX_SOURCES = 16  # sources tracked at once (the least recently heard is forgotten): bounded memory
_ARRIVAL_AGES = 32  # arrival ages kept per source for the median
MAX_SOURCE_CHARS = 80


@dataclass(frozen=True)
class GateConfig:
    deadline_s: float = 0.100  # a setpoint older than this is never sent
    future_skew_s: float = 0.020  # allowed lead of a setpoint's clock over ours
    quaternion_tolerance: float = 1e-3  # | 1 - |q| | up to this is normalised, beyond rejected
    max_body_rate_rad_s: float = 20.0
    max_abs_position_m: float = 10_000.0
    max_speed_m_s: float = 50.0
    handover_s: float = 0.5  # another source may take the vehicle once the holder had nothing forwarded this long


@dataclass
class SourceTrack:
    """What the gate did with one source's setpoints."""

    forwarded: int = 0
    rejected: int = 0
    last_rejection: str = ""
    last_rx_us: int = 0
    last_forwarded_us: int = 0
    arrival_ages_us: deque = field(default_factory=lambda: deque(maxlen=_ARRIVAL_AGES))


@dataclass(frozen=True)
class AttitudeCommand:
    """A checked attitude setpoint, ready for SET_ATTITUDE_TARGET."""

    t_us: int
    q_wxyz: tuple[float, float, float, float]
    thrust: float | None
    thrust_body: tuple[float, float, float] | None
    body_rates: tuple[float, float, float] | None


@dataclass(frozen=True)
class PositionCommand:
    """A checked position setpoint, ready for SET_POSITION_TARGET_LOCAL_NED."""

    t_us: int
    position_ned_m: tuple[float, float, float]
    yaw_rad: float
    velocity_ned_m_s: tuple[float | None, float | None, float | None]


@dataclass
class Verdict:
    ok: bool
    reason: str = ""
    detail: str = ""
    command: AttitudeCommand | PositionCommand | None = None


_THRUST_BODY_EPS = 1e-9  # |thrust_body| <= 1 up to float rounding (0.6, 0, -0.8 is exactly full thrust)


def _finite(*values: float) -> bool:
    try:
        return all(math.isfinite(v) for v in values)
    except TypeError:
        return False


@dataclass
class SetpointGate:
    config: GateConfig = field(default_factory=GateConfig)
    rejections: dict[str, int] = field(default_factory=dict)
    forwarded: int = 0
    clock_resets: int = 0  # duplicate references dropped because the host clock stepped back
    handovers: int = 0  # the vehicle passed from one source to another
    holder: str | None = None  # the source whose setpoint was forwarded last
    sources: dict[str, SourceTrack] = field(default_factory=dict)
    _last_t_us: dict[tuple[str, str], int] = field(default_factory=dict)
    _recent: dict[tuple[str, str], tuple[deque, set]] = field(default_factory=dict)

    # --- bookkeeping --------------------------------------------------------------------

    def reject(self, reason: str, detail: str = "") -> Verdict:
        self.rejections[reason] = self.rejections.get(reason, 0) + 1
        return Verdict(False, reason, detail)

    def _track(self, source: str, now_us: int) -> SourceTrack:
        track = self.sources.get(source)
        if track is None:
            if len(self.sources) >= _MAX_SOURCES:
                victims = [s for s in self.sources if s != self.holder]
                self.sources.pop(min(victims, key=lambda s: self.sources[s].last_rx_us))
            track = self.sources[source] = SourceTrack()
        track.last_rx_us = now_us
        return track

    def _judged(self, source: str, t_us: int, now_us: int, verdict: Verdict) -> Verdict:
        """Book ``verdict`` on ``source``'s track."""
        track = self._track(source, now_us)
        if t_us > 0:
            track.arrival_ages_us.append(now_us - t_us)
        if verdict.ok:
            track.forwarded += 1
            track.last_forwarded_us = now_us
        else:
            track.rejected += 1
            track.last_rejection = verdict.reason
        return verdict

    def _holder_check(self, source: str, now_us: int) -> Verdict | None:
        holder = self.holder
        if holder is None or holder == source:
            return None
        held = self.sources.get(holder)
        if held is not None and now_us - held.last_forwarded_us < self.config.handover_s * 1e6:
            return self.reject("other_source", f"the vehicle is held by {holder or '(unnamed)'}")
        return None

    def _timing(self, kind: str, source: str, t_us: int, now_us: int) -> Verdict | None:
        c = self.config
        if t_us <= 0:
            return self.reject("stale", "no timestamp (t_us = 0)")
        age_us = now_us - t_us
        if age_us > c.deadline_s * 1e6:
            return self.reject("stale", f"{age_us / 1000:.1f} ms old (deadline {c.deadline_s * 1000:.0f} ms)")
        if -age_us > c.future_skew_s * 1e6:
            return self.reject("future", f"{-age_us / 1000:.1f} ms in the future")
        stream = (kind, source)
        last = self._last_t_us.get(stream)
        if last is not None and last - now_us > c.future_skew_s * 1e6:
            # the last setpoint sent is now "from the future": our clock stepped back since
            self._last_t_us.pop(stream)
            self.clock_resets += 1
            last = None
        if last is not None and t_us <= last:
            return self.reject("duplicate", f"t_us {t_us} not newer than the last sent {last}")
        recent = self._recent.get(stream)
        if recent is not None and t_us in recent[1]:
            return self.reject("duplicate", f"t_us {t_us} was sent already (before the host clock stepped back)")
        return self._holder_check(source, now_us)

    def _accept(self, kind: str, source: str, cmd: AttitudeCommand | PositionCommand) -> Verdict:
        stream = (kind, source)
        self._last_t_us[stream] = cmd.t_us
        order, seen = self._recent.setdefault(stream, (deque(), set()))
        order.append(cmd.t_us)
        seen.add(cmd.t_us)
        if len(order) > _RECENT:
            seen.discard(order.popleft())
        if len(self._recent) > 2 * _MAX_SOURCES:  # streams of sources long gone
            live = set(self.sources) | {source}
            for k in [k for k in self._recent if k[1] not in live]:
                self._recent.pop(k)
                self._last_t_us.pop(k, None)
        if self.holder != source:
            if self.holder is not None:
                self.handovers += 1
            self.holder = source
        self.forwarded += 1
        return Verdict(True, command=cmd)

    def source_stats(self, now_us: int) -> list[SetpointSourceStats]:
        """Each tracked source, the holder first."""
        out = []
        for name, t in sorted(self.sources.items(), key=lambda kv: (kv[0] != self.holder, -kv[1].last_rx_us)):
            ages = sorted(t.arrival_ages_us)
            median = ages[len(ages) // 2] / 1000 if ages else math.nan
            out.append(SetpointSourceStats(source=name, forwarded=t.forwarded, rejected=t.rejected,
                                           last_rejection=t.last_rejection, arrival_age_ms=round(median, 3),
                                           last_rx_age_s=round((now_us - t.last_rx_us) / 1e6, 3)))
        return out

    # --- attitude -----------------------------------------------------------------------

    def check_attitude(self, sp: AttitudeSetpoint, now_us: int, link_up: bool = True) -> Verdict:
        source = str(sp.source)[:MAX_SOURCE_CHARS]
        return self._judged(source, sp.t_us, now_us, self._check_attitude(sp, source, now_us, link_up))

    def _check_attitude(self, sp: AttitudeSetpoint, source: str, now_us: int, link_up: bool) -> Verdict:
        c = self.config
        q = sp.q_wxyz
        thrust, tb, rates = sp.thrust, sp.thrust_body, sp.body_rates_frd_rad_s
        values = list(q) + ([thrust] if thrust is not None else []) + (list(tb) if tb is not None else [])
        values += list(rates) if rates is not None else []
        if not _finite(*values):
            return self.reject("non_finite", "NaN or inf in the attitude setpoint")
        n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        if abs(1.0 - n) > c.quaternion_tolerance:
            return self.reject("quaternion_norm", f"|q| = {n:.6f}")
        if thrust is None and tb is None:
            return self.reject("thrust_missing", "neither thrust nor thrust_body")
        if thrust is not None and tb is not None:
            return self.reject("thrust_ambiguous", "both thrust and thrust_body")
        if thrust is not None and not 0.0 <= thrust <= 1.0:
            return self.reject("thrust_range", f"thrust {thrust} outside [0, 1]")
        if tb is not None:
            mag = math.sqrt(tb[0] * tb[0] + tb[1] * tb[1] + tb[2] * tb[2])
            if mag > 1.0 + _THRUST_BODY_EPS:
                return self.reject("thrust_body_range", f"|thrust_body| = {mag:.4f} > 1 for {tuple(tb)}")
            if tb[2] > 0.0:
                return self.reject("thrust_body_direction",
                                   f"thrust_body[2] = {tb[2]} > 0 points down (upward thrust is negative z)")
        if rates is not None and not all(abs(v) <= c.max_body_rate_rad_s for v in rates):
            return self.reject("body_rates_range", f"body rates {tuple(rates)} beyond {c.max_body_rate_rad_s} rad/s")
        bad = self._timing("attitude", source, sp.t_us, now_us)
        if bad is not None:
            return bad
        if not link_up:
            return self.reject("link_down", "no heartbeat from the autopilot")
        qn = (q[0] / n, q[1] / n, q[2] / n, q[3] / n)
        cmd = AttitudeCommand(
            t_us=sp.t_us, q_wxyz=qn, thrust=None if thrust is None else float(thrust),
            thrust_body=None if tb is None else (float(tb[0]), float(tb[1]), float(tb[2])),
            body_rates=None if rates is None else (float(rates[0]), float(rates[1]), float(rates[2])),
        )
        return self._accept("attitude", source, cmd)

    # --- position -----------------------------------------------------------------------

    def check_position(self, sp: PositionSetpoint, now_us: int, link_up: bool = True) -> Verdict:
        source = str(sp.source)[:MAX_SOURCE_CHARS]
        return self._judged(source, sp.t_us, now_us, self._check_position(sp, source, now_us, link_up))

    def _check_position(self, sp: PositionSetpoint, source: str, now_us: int, link_up: bool) -> Verdict:
        c = self.config
        vel = (sp.vx_ned_m_s, sp.vy_ned_m_s, sp.vz_ned_m_s)
        given = [v for v in vel if v is not None]
        if not _finite(sp.x_ned_m, sp.y_ned_m, sp.z_ned_m, sp.yaw_rad, *given):
            return self.reject("non_finite", "NaN or inf in the position setpoint")
        if not all(abs(v) <= c.max_abs_position_m for v in (sp.x_ned_m, sp.y_ned_m, sp.z_ned_m)):
            return self.reject("position_range", f"position beyond {c.max_abs_position_m} m")
        if abs(sp.yaw_rad) > 4 * math.pi:
            return self.reject("yaw_range", f"yaw {sp.yaw_rad} rad")
        if not all(abs(v) <= c.max_speed_m_s for v in given):
            return self.reject("velocity_range", f"velocity beyond {c.max_speed_m_s} m/s")
        bad = self._timing("position", source, sp.t_us, now_us)
        if bad is not None:
            return bad
        if not link_up:
            return self.reject("link_down", "no heartbeat from the autopilot")
        cmd = PositionCommand(
            t_us=sp.t_us, position_ned_m=(float(sp.x_ned_m), float(sp.y_ned_m), float(sp.z_ned_m)),
            yaw_rad=float(sp.yaw_rad), velocity_ned_m_s=tuple(None if v is None else float(v) for v in vel),
        )
        return self._accept("position", source, cmd)
