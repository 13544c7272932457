"""The controller service: the sequencer and the control law wired to Zenoh.

Subscribes the estimate (the control law runs on each one), the vehicle status, PX4's status
texts, PX4's local position (x, y for position hold) and PX4's attitude (heading to hold);
publishes attitude setpoints and the controller status; sends commands through the bridge's
command query on worker threads, so the control loop never blocks on PX4.

Python API: :func:`run_mission` flies one mission and returns a
:class:`~services.controller.mission.MissionResult`.
"""

from __future__ import annotations

import math
import queue
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from schemas import keys
from schemas.messages import (
    AttitudeSetpoint,
    ControllerStatus,
    PositionSetpoint,
    SeqGaps,
    VehicleCommandResult,
)
from services.controller.actions import Action, PublishStatus, SendCommand, SendPositionSetpoint, SendSetpoint
from services.controller.altitude import AltitudeGains
from services.controller.config import (
    EXIT_CONFIG,
    EXIT_MISSION_FAILED,
    ControllerConfig,
    build_parser,
    config_from_args,
)
from services.controller.horizontal import HorizontalGains
from services.controller.mission import (
    Mission,
    MissionResult,
)
from services.controller.sequencer import Sequencer
from services.controller.sequencer_config import SequencerConfig
from services.runtime import (
    ConfigError,
    QueryError,
    RuntimeConfig,
    Service,
    mono_s,
    now_us,
)


def run_mission(
    mission: Mission,
    runtime: RuntimeConfig,
    sequencer: SequencerConfig | None = None,
    altitude: AltitudeGains | None = None,
    horizontal: HorizontalGains | None = None,
    *,
    stay: bool = False,
    tick_hz: float = 50.0,
    stop_event: threading.Event | None = None,
    on_status: Callable[[ControllerStatus], None] | None = None,
    stop_timeout_s: float = 8.0,
) -> MissionResult:
    """Fly ``mission`` through the bridge on the Zenoh mesh of ``runtime``; return when done.

    ``stop_event`` (set from another thread) stops it early, as SIGTERM does: in flight PX4 is
    commanded to LAND (retried, confirmed in the status), an arm command in flight is waited for
    and undone; this takes at most ``stop_timeout_s``. Signal handlers are installed only on the
    main thread.
    """
    conf = ControllerConfig(runtime=runtime, mission=mission, sequencer=sequencer or SequencerConfig(),
                            altitude=altitude or AltitudeGains(), horizontal=horizontal or HorizontalGains(),
                            stay=stay, tick_hz=tick_hz, stop_timeout_s=stop_timeout_s)
    return _run(conf, stop_event, on_status)


def _run(conf: ControllerConfig, stop_event: threading.Event | None,
         on_status: Callable[[ControllerStatus], None] | None) -> MissionResult:
    install = threading.current_thread() is threading.main_thread()
    with Service("controller", conf.runtime, install_signal_handlers=install) as svc:
        seq = Sequencer(conf.mission, conf.sequencer, conf.altitude, conf.horizontal, source=svc.source_name)
        lock = threading.Lock()
        sp_pub = svc.publisher(keys.ATTITUDE_SETPOINT)
        pos_pub = svc.publisher(keys.POSITION_SETPOINT)
        st_pub = svc.publisher(keys.CONTROLLER_STATUS)
        commands: queue.Queue[SendCommand] = queue.Queue()
        logged = [0]
        counters = svc.counters
        counters.update(setpoints=0, commands=0, command_failures=0, estimates=0, statuses=0, estimates_dropped_old=0,
                        own_stalls=0, ride_throughs=0, estimates_not_answered=0, estimate_seq_gaps=0)
        estimate_seq = SeqGaps()  # the estimator's numbering
        # ends the ticker and the command workers; set only after the stop sequence (not by SIGTERM,
        # which sets svc.stop_event: the sequencer must keep running to land or disarm first)
        halt = threading.Event()

        def execute(actions: list[Action]) -> None:
            log_transitions()
            for a in actions:
                if isinstance(a, SendSetpoint):
                    sp_pub.put(AttitudeSetpoint(t_us=now_us(), q_wxyz=a.q_wxyz, thrust=a.thrust,
                                                sample_t_us=a.sample_t_us, sample_rx_us=a.sample_rx_us,
                                                sample_pub_us=a.sample_pub_us, estimate_pub_us=a.estimate_pub_us,
                                                source=seq.source))
                    counters["setpoints"] += 1
                elif isinstance(a, SendPositionSetpoint):
                    pos_pub.put(PositionSetpoint(t_us=now_us(), x_ned_m=a.x_ned_m, y_ned_m=a.y_ned_m,
                                                 z_ned_m=a.z_ned_m, yaw_rad=a.yaw_rad, source=seq.source))
                    counters["setpoints"] += 1
                elif isinstance(a, SendCommand):
                    counters["commands"] += 1
                    commands.put(a)
                elif isinstance(a, PublishStatus):
                    msg = a.status
                    msg.t_us = now_us()
                    st_pub.put(msg)
                    if on_status is not None:
                        on_status(msg)

        def log_transitions() -> None:
            while logged[0] < len(seq.timeline):
                _t, phase, reason = seq.timeline[logged[0]]
                logged[0] += 1
                level = svc.log.warning if phase in ("FAILSAFE", "ABORTED") or "retry" in reason else svc.log.info
                level("%s: %s", phase, reason, extra={"fields": {"phase": phase}})
                svc.set_state("running" if phase not in ("FAILSAFE", "ABORTED") else "degraded", f"{phase}: {reason}")

        last_feed = [math.inf]  # no stall before the first event

        def feed(fn: Callable[..., list[Action]], *args: Any) -> None:
            with lock:
                now = mono_s()
                # the ticker feeds every 1/tick_hz: a longer silence means this process did not run
                gap = now - last_feed[0]
                last_feed[0] = now
                if gap > conf.stall_gap_s:
                    svc.log.warning("the controller did not run for %.0f ms (stopped or starved)", gap * 1000)
                    counters["own_stalls"] += 1
                    execute(seq.resumed_after_stall(now, gap - 1.0 / conf.tick_hz))
                execute(fn(*args, now))
                counters["ride_throughs"] = seq.ride_throughs

        def on_estimate(msg: Any) -> None:
            counters["estimates"] += 1
            counters["estimate_seq_gaps"] += estimate_seq.update(msg.seq)  # lost on the way
            feed(seq.on_estimate, msg)
            counters["estimates_dropped_old"] = seq.estimates_dropped
            counters["estimates_not_answered"] = seq.estimates_not_answered  # faster than max_setpoint_hz

        def on_vehicle_status(msg: Any) -> None:
            counters["statuses"] += 1
            feed(seq.on_status, msg)

        def on_text(msg: Any) -> None:
            svc.log.info("PX4: %s", msg.text, extra={"fields": {"severity": msg.severity_name}})
            feed(seq.on_text, msg.text)

        # the loop's path: on Zenoh's receive thread (the sequencer's step is short and never blocks;
        # commands go to the workers' queue)
        svc.subscribe(keys.ESTIMATOR_STATE, on_estimate, direct=True)
        svc.subscribe(keys.VEHICLE_STATUS, on_vehicle_status)
        svc.subscribe(keys.STATUSTEXT, on_text)
        svc.subscribe(keys.LOCAL_POSITION, lambda m: feed(seq.on_local_position, m))
        svc.subscribe(keys.ATTITUDE, lambda m: feed(seq.on_px4_attitude, m))

        def query(a: SendCommand) -> tuple[VehicleCommandResult | None, str]:
            req = a.request
            desc = req.command + (f" {req.mode}" if req.mode else "")
            svc.log.info("command %s", desc)
            try:
                res = svc.query(keys.VEHICLE_COMMAND, req, timeout_s=req.timeout_s + conf.query_margin_s)
            except QueryError as exc:
                counters["command_failures"] += 1
                svc.log.warning("command %s: no answer: %s", desc, exc)
                return None, str(exc)
            if not res.ok:
                counters["command_failures"] += 1
            svc.log.info("command %s -> %s %s", desc, "ok" if res.ok else "refused", res.result_name,
                         extra={"fields": {"texts": "|".join(res.status_texts), "message": res.message}})
            return res, ""

        def command_worker() -> None:
            while not halt.is_set():
                try:
                    a = commands.get(timeout=0.2)
                except queue.Empty:
                    continue
                res, err = query(a)
                feed(seq.on_command_result, a.token, res, err)

        for i in range(max(1, conf.command_workers)):
            svc.spawn(command_worker, f"command-{i}")

        period = 1.0 / conf.tick_hz

        def ticker() -> None:
            while not halt.wait(period):
                feed(seq.tick)

        svc.spawn(ticker, "tick")
        ext_stop = stop_event or threading.Event()
        while not svc.stopping and not ext_stop.is_set():
            if seq.done and not conf.stay:
                break
            svc.wait(0.05)

        if not seq.done:
            # SIGTERM / stop: the sequencer keeps running (events, ticks, command workers) through
            # its stop sequence: LAND until PX4 is landing or has left OFFBOARD, or disarming
            reason = svc.exit_reason or ("stop requested" if ext_stop.is_set() else "stopping")
            svc.stop_event.set()
            t_stop = mono_s()
            with lock:
                execute(seq.stop(t_stop, reason))
            while not seq.done and mono_s() - t_stop < conf.stop_timeout_s:
                halt.wait(0.05)
            with lock:
                if not seq.done:
                    seq.expire(mono_s(), f"the controller exits {conf.stop_timeout_s:g} s after the stop request")
                log_transitions()
        halt.set()
        # the final status, a few times so that late joiners and lossy links see it
        for _ in range(3):
            with lock:
                execute([PublishStatus(seq.status_message())])
            time.sleep(0.05)
        result = seq.result()
        svc.log.log(20 if result.success else 30, "mission %s: %s (%s)",
                    "succeeded" if result.success else "failed", result.reason, result.phase)
    return result


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        conf = config_from_args(args)
    except ConfigError as exc:
        print(f"controller: configuration error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    try:
        result = _run(conf, None, None)
    except SystemExit as exc:
        # stopped before the mesh was reachable (the runtime's clean stop, exit 0): for the
        # controller that is a mission not flown, which its exit code must say (compose's
        # --exit-code-from controller reports it as the deployment's)
        if exc.code in (0, None):
            print("controller: stopped before the mission could start", file=sys.stderr)
            return EXIT_MISSION_FAILED
        raise
    return 0 if result.success else EXIT_MISSION_FAILED


if __name__ == "__main__":
    sys.exit(main())
