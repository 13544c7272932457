"""Fly the sequencer against the socket-free sim (``services.sim.batch.BatchSim``), in sim time.

This is the controller's own closed loop without processes: the same :class:`Sequencer` the
service runs, fed with what the bridge and the estimator would publish, its actions carried out
on the emulated PX4. Used by ``bench/report_controller.py`` and by tests.

What it models of the real stack (all configurable):

- the estimate: the project's EKF core (``services.estimator.ekf``, model ``default``) fed with
  the sim's IMU, baro, GPS, PX4's heading and status and the commanded thrust, as the estimator
  service does by default; or, asked for (``estimate_source="local_position"``), PX4's
  LocalPosition z / vz as the controller's fallback flies it (``estimate_source`` says which);
- setpoint latency: a setpoint computed on IMU sample k reaches PX4 after ``setpoint_delay_steps``
  physics steps;
- command round trip: a command reaches PX4 after ``command_delay_s / 2`` and its answer comes
  back after ``command_delay_s``;
- PX4's 1 Hz HEARTBEAT: the mode and armed bit in VehicleStatus change only on a heartbeat
  (``heartbeat_hz``), as the bridge sees them over MAVLink; landed state comes at 5 Hz;
- PX4's pre-arm report (SYS_STATUS PREARM_CHECK, ``VehicleStatus.prearm_ok``): as the sim says,
  or hidden (``report_prearm=False``: an autopilot that does not report it).

The sequencer's clock (``now``) is sim time: each message at its own sample time (``t_us``),
ticks and command answers at the current sim time, never going backwards.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import msgspec

from schemas.messages import (
    AttitudeSetpoint,
    BaroAltitude,
    EstimatorHealth,
    EstimatorState,
    GpsSample,
    GroundTruth,
    ImuSample,
    LocalPosition,
    Px4Attitude,
    StatusText,
    VehicleCommandResult,
    VehicleStatus,
)
from services.cli.sitl.analysis import Flight
from services.controller.actions import PublishStatus, SendCommand, SendSetpoint
from services.controller.altitude import AltitudeGains
from services.controller.horizontal import HorizontalGains
from services.controller.mission import Mission
from services.controller.sequencer import Sequencer
from services.controller.sequencer_config import SequencerConfig
from services.estimator.convert import estimator_state, feed_attitude, feed_baro, feed_gps, feed_imu, feed_status
from services.estimator.ekf import make_ekf
from services.px4.mavlink import RESULT_NAMES
from services.sim.batch import BatchSim

RECORD_ESTIMATE_HZ = 100.0  # estimates kept for the analysis (as flightstack sitl reads a recording)


@dataclass
class Sample:
    t: float
    phase: str
    z_est: float
    vz_est: float
    z_sp: float
    thrust: float
    hover: float


@dataclass
class TruthSample:
    t: float
    x: float
    y: float
    z: float
    vz: float
    on_ground: bool
    armed: bool
    nav: str


@dataclass
class FlightLog:
    samples: list[Sample] = field(default_factory=list)
    truth: list[TruthSample] = field(default_factory=list)
    setpoints: list[tuple[float, float]] = field(default_factory=list)  # (t, thrust)
    commands: list[tuple[float, str, str | None, int, list[str]]] = field(default_factory=list)
    texts: list[tuple[float, str]] = field(default_factory=list)
    first_setpoint_t: float | None = None
    armed_offboard_t: float | None = None  # first time PX4 itself was armed in OFFBOARD
    status_armed_offboard_t: float | None = None  # ... and the status (heartbeat) showed it


class BatchFlight:
    """One vehicle in the batch sim with the controller's sequencer in the loop."""

    def __init__(
        self,
        mission: Mission,
        sequencer: SequencerConfig | None = None,
        altitude: AltitudeGains | None = None,
        horizontal: HorizontalGains | None = None,
        *,
        seed: int = 1,
        noise: float = 1.0,
        boot_arming_delay_s: float | None = None,
        sim_kwargs: dict[str, Any] | None = None,
        estimate_source: str = "ekf",  # or "local_position"
        setpoint_delay_steps: int = 2,
        command_delay_s: float = 0.02,
        heartbeat_hz: float = 1.0,
        heartbeat_phase_s: float = 0.37,
        report_prearm: bool = True,
    ) -> None:
        if estimate_source not in ("ekf", "local_position"):
            raise ValueError(f"estimate_source {estimate_source!r} is not ekf or local_position")
        self.sim = BatchSim(seed=seed, noise=noise, imu_hz=250.0, boot_arming_delay_s=boot_arming_delay_s,
                            **(sim_kwargs or {}))
        self.seq = Sequencer(mission, sequencer, altitude, horizontal)
        self.log = FlightLog()
        # what flightstack sitl would record, on the sim clock (pub_us = sim time): judged by the
        # same analysis (services.cli.sitl.analysis) as every recorded flight
        self.record = Flight()
        self._last_recorded_est_t = -math.inf
        self.ekf = make_ekf("default") if estimate_source == "ekf" else None
        self.estimate_source = ("ekf (services.estimator, model default; altimeter: baro, GPS)" if self.ekf is not None
                                else "PX4 LocalPosition z/vz (asked for)")
        self.setpoint_delay_steps = max(1, int(setpoint_delay_steps))
        self.command_delay_s = command_delay_s
        self.hb_period = 1.0 / heartbeat_hz if heartbeat_hz > 0 else 0.0
        self._next_hb = heartbeat_phase_s
        self._last_hb = heartbeat_phase_s - self.hb_period
        self._hb: tuple[bool, int, str, int, int] | None = None
        self._raw_status: VehicleStatus | None = None
        self.estimates_on = True  # False: the estimator "dies"
        self._sp_queue: list[tuple[int, SendSetpoint]] = []
        self._cmd_queue: list[tuple[float, str, SendCommand, Any]] = []  # (due, stage, cmd, result)
        self._lp: LocalPosition | None = None
        self._att: Px4Attitude | None = None
        self.hooks: list[Callable[[BatchFlight], None]] = []
        self.report_prearm = report_prearm
        self._clock = -math.inf  # the last `now` given to the sequencer (never goes back)
        self.clock_log: list[float] | None = None  # if a list: every `now` given to the sequencer

    # --- time ---------------------------------------------------------------------------

    @property
    def t(self) -> float:
        return self.sim.time_s

    def _now(self, t: float | None = None) -> float:
        """The sequencer's clock: ``t`` (a message's sample time; default: the sim's time now),
        never earlier than what it was already told."""
        t = self.t if t is None else t
        if t < self._clock:
            t = self._clock
        self._clock = t
        if self.clock_log is not None:
            self.clock_log.append(t)
        return t

    # --- actions ------------------------------------------------------------------------

    def _take(self, actions: list) -> None:
        for a in actions:
            if isinstance(a, SendSetpoint):
                self._sp_queue.append((self.sim.core.steps + self.setpoint_delay_steps, a))
                if self.ekf is not None:  # the estimator service's thrust model hears every setpoint
                    self.ekf.thrust(a.sample_t_us or self.sim.core.t_us, a.thrust)
                t_sp = self._clock if math.isfinite(self._clock) else self.t  # when it was computed
                self.log.setpoints.append((t_sp, a.thrust))
                if self.log.first_setpoint_t is None:
                    self.log.first_setpoint_t = t_sp
                t_us = round(t_sp * 1e6)
                self.record.setpoints.append(AttitudeSetpoint(t_us=t_us, pub_us=t_us, q_wxyz=a.q_wxyz,
                                                              thrust=a.thrust, sample_t_us=a.sample_t_us))
            elif isinstance(a, SendCommand):
                self._cmd_queue.append((self.t + self.command_delay_s / 2, "send", a, None))
            elif isinstance(a, PublishStatus):
                t_us = round((self._clock if math.isfinite(self._clock) else self.t) * 1e6)
                self.record.controller.append(msgspec.structs.replace(a.status, t_us=t_us, pub_us=t_us))

    def _run_command(self, a: SendCommand) -> VehicleCommandResult:
        req = a.request
        kw = {"mode": req.mode} if req.command == "set_mode" else {}
        try:
            result, texts = self.sim.command(req.command, **kw)
        except ValueError as exc:
            return VehicleCommandResult(command=req.command, ok=False, result=-1, message=str(exc))
        self.log.commands.append((self.t, req.command, req.mode, result, list(texts)))
        return VehicleCommandResult(command=req.command, ok=result == 0, result=result,
                                    result_name=RESULT_NAMES.get(result, str(result)), status_texts=list(texts),
                                    acks=[result])

    def _service_queues(self) -> None:
        steps = self.sim.core.steps
        if self._sp_queue:
            keep = []
            for due, sp in self._sp_queue:
                if due <= steps:
                    self.sim.set_attitude_target(sp.q_wxyz, thrust=sp.thrust)
                else:
                    keep.append((due, sp))
            self._sp_queue = keep
        if self._cmd_queue:
            now = self.t
            keep2 = []
            for item in self._cmd_queue:
                due, stage, cmd, res = item
                if due > now + 1e-9:
                    keep2.append(item)
                elif stage == "send":
                    keep2.append((due + self.command_delay_s / 2, "answer", cmd, self._run_command(cmd)))
                else:
                    self._take(self.seq.on_command_result(cmd.token, res, "", self._now()))
            self._cmd_queue = keep2

    # --- messages -----------------------------------------------------------------------

    def _status(self, st: VehicleStatus) -> VehicleStatus:
        if self.hb_period <= 0:
            return st
        if self._hb is None:
            self._hb = (st.armed, st.nav_state, st.nav_state_name, st.base_mode, st.custom_mode)
        link = msgspec.structs.replace(st.link, last_heartbeat_age_s=max(0.0, self.t - self._last_hb))
        return msgspec.structs.replace(st, armed=self._hb[0], nav_state=self._hb[1], nav_state_name=self._hb[2],
                                       base_mode=self._hb[3], custom_mode=self._hb[4], link=link,
                                       prearm_ok=st.prearm_ok if self.report_prearm else None)

    def _heartbeat(self) -> None:
        if self.hb_period > 0 and self.t >= self._next_hb:
            self._last_hb = self._next_hb
            self._next_hb += self.hb_period
            ap = self.sim.autopilot
            hb = (ap.armed, ap.nav_state, ap.nav_state_name, ap.base_mode, ap.custom_mode)
            changed = hb != self._hb
            self._hb = hb
            if changed and self._raw_status is not None:  # the bridge publishes a status on change
                self._handle(self._raw_status, at=self.t)

    def _estimate_from_ekf(self, m: ImuSample) -> EstimatorState | None:
        """The estimator service's estimate of this IMU sample (convert's builder: the attitude, the
        vertical and the horizontal channel, the health), None while initialising."""
        ekf = self.ekf
        feed_imu(ekf, m)
        if not ekf.initialised:
            return None
        return estimator_state(ekf, m.t_us, "baro")

    def _estimate_from_lp(self, m: ImuSample) -> EstimatorState | None:
        lp, att = self._lp, self._att
        if lp is None:
            return None
        return EstimatorState(
            t_us=m.t_us, model="local_position", roll_rad=att.roll_rad if att else 0.0,
            pitch_rad=att.pitch_rad if att else 0.0, yaw_rate_rad_s=0.0, z_ned_m=lp.z_ned_m, vz_ned_m_s=lp.vz_ned_m_s,
            health=EstimatorHealth(initialised=True, healthy=True),
        )

    def _handle(self, m: Any, at: float | None = None) -> None:
        """Feed one sim message to the sequencer at its sample time (or ``at``)."""
        seq = self.seq
        t_msg = m.t_us * 1e-6 if at is None else at
        if isinstance(m, ImuSample):
            est = self._estimate_from_ekf(m) if self.ekf is not None else self._estimate_from_lp(m)
            if est is not None and self.estimates_on:
                t = self._now(t_msg)
                self._take(seq.on_estimate(est, t))
                self.log.samples.append(Sample(t, seq.phase.value, est.z_ned_m, est.vz_ned_m_s, seq.z_sp,
                                               seq.thrust, seq.alt.hover))
                if t - self._last_recorded_est_t >= 1.0 / RECORD_ESTIMATE_HZ:
                    self._last_recorded_est_t = t
                    self.record.estimates.append(est)
        elif isinstance(m, LocalPosition):
            self._lp = m
            self.record.px4_local.append(m)
            self._take(seq.on_local_position(m, self._now(t_msg)))
        elif isinstance(m, BaroAltitude | GpsSample):
            if self.ekf is not None:  # the estimator service's default inputs
                feed_baro(self.ekf, m) if isinstance(m, BaroAltitude) else feed_gps(self.ekf, m)
        elif isinstance(m, Px4Attitude):
            self._att = m
            self.record.px4_attitude.append(m)
            if self.ekf is not None:
                feed_attitude(self.ekf, m)
            self._take(seq.on_px4_attitude(m, self._now(t_msg)))
        elif isinstance(m, VehicleStatus):
            self._raw_status = m
            st = self._status(m)
            t = self._now(t_msg)
            if self.ekf is not None:
                feed_status(self.ekf, st)  # as the estimator service does
            if self.log.status_armed_offboard_t is None and st.armed and st.nav_state_name == "OFFBOARD":
                self.log.status_armed_offboard_t = t
            self.record.vehicle.append(msgspec.structs.replace(st, pub_us=round(t * 1e6)))
            self._take(seq.on_status(st, t))
        elif isinstance(m, StatusText):
            t = self._now(t_msg)
            self.log.texts.append((t, m.text))
            self._take(seq.on_text(m.text, t))
        elif isinstance(m, GroundTruth):
            p = m.position_ned_m
            self.log.truth.append(TruthSample(m.t_us * 1e-6, p[0], p[1], p[2], m.velocity_ned_m_s[2], m.on_ground,
                                              m.armed, m.nav_state_name))
            if self.log.armed_offboard_t is None and m.armed and m.nav_state_name == "OFFBOARD":
                self.log.armed_offboard_t = m.t_us * 1e-6
            self.record.truth.append(msgspec.structs.replace(m, pub_us=m.t_us))

    # --- running ------------------------------------------------------------------------

    def step(self, n_steps: int = 4) -> None:
        self._heartbeat()
        self._service_queues()
        for m in self.sim.step(n_steps):
            self._handle(m)
        self._service_queues()
        if self.sim.core.steps % 20 == 0:
            self._take(self.seq.tick(self._now()))
        for h in self.hooks:
            h(self)

    def run_until(self, pred: Callable[[BatchFlight], bool], timeout_s: float) -> bool:
        end = self.t + timeout_s
        while self.t < end:
            self.step()
            if pred(self):
                return True
        return False

    def run_for(self, seconds: float) -> None:
        end = self.t + seconds
        while self.t < end - 1e-9:
            self.step()

    def fly(self, timeout_s: float = 300.0, after_s: float = 3.0) -> bool:
        """Run until the sequencer is done (plus ``after_s`` to see what PX4 does); True if done."""
        done = self.run_until(lambda f: f.seq.done, timeout_s)
        self.run_for(after_s)
        return done

    def truth_height(self) -> float:
        """Height of the vehicle above its start point (truth), m up."""
        if not self.log.truth:
            return 0.0
        return self.log.truth[0].z - self.log.truth[-1].z


def wait_boot(flight: BatchFlight, seconds: float) -> None:
    """Run the sim alone (no controller events) for ``seconds``: PX4 booting before the controller starts."""
    end = flight.t + seconds
    while flight.t < end:
        flight._heartbeat()
        for m in flight.sim.step(20):
            if isinstance(m, GroundTruth):
                flight._handle(m)
            elif isinstance(m, ImuSample) and flight.ekf is not None:
                flight._estimate_from_ekf(m)
            elif isinstance(m, LocalPosition):
                flight._lp = m
            elif isinstance(m, BaroAltitude | GpsSample | Px4Attitude | VehicleStatus) and flight.ekf is not None:
                _feed(flight.ekf, m)


def _feed(ekf, m) -> None:
    if isinstance(m, BaroAltitude):
        feed_baro(ekf, m)
    elif isinstance(m, GpsSample):
        feed_gps(ekf, m)
    elif isinstance(m, VehicleStatus):
        feed_status(ekf, m)
    else:
        feed_attitude(ekf, m)


def rms(values: list[float]) -> float:
    return math.sqrt(math.fsum(v * v for v in values) / len(values)) if values else math.nan
