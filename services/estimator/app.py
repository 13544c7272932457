"""The estimator service: IMU + altimeter in, EstimatorState out on every IMU sample.

Subscribes ``uav/<v>/sensors/imu`` (ImuSample) and the altimeter, ``sensors/baro`` (BaroAltitude:
the raw barometer PX4 streams; the default) or ``sensors/local_position`` (LocalPosition.z_ned_m,
PX4's EKF2 height, ``--altimeter local_position``), and for the default model also
``sensors/gps`` (altitude, north/east velocity; position and velocity of the horizontal channel),
``px4/attitude`` (heading, to rotate the GPS velocity), ``px4/status`` (on the ground / armed)
and ``cmd/attitude_setpoint`` (the commanded thrust of the thrust model). Publishes
``uav/<v>/estimator/state`` (EstimatorState) with the state, covariance, innovations, NIS and
health (the horizontal channel's in ``horizontal``), for every IMU sample the filter uses (initialising
included, with ``health.initialised`` false; a rejected or non-propagated sample publishes
nothing new); its ``t_us`` is that IMU sample's.

The covariance goes on ``estimator/covariance`` (EstimatorCovariance) at 10 Hz, not in every
estimate: it is two thirds of the estimate's bytes and half its building time.

Threading: the IMU sample is handled on Zenoh's receive thread itself (a direct callback: no
hand-off to a Python thread on the loop's path). The work per IMU sample (one filter step,
~25 µs, plus building and encoding the message, ~10 µs) is done right there under one lock shared
with the other callbacks (zenoh-python's threads; each only feeds its sample), so the estimate is
published in IMU order without a queue and without blocking (the publisher drops rather than
blocks under congestion). A watchdog thread reports a stale IMU and copies the counters into the
1 Hz health message.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading

import zenoh

from schemas import keys
from schemas.messages import (
    AttitudeSetpoint,
    BaroAltitude,
    GpsSample,
    ImuSample,
    LocalPosition,
    Px4Attitude,
    SeqGaps,
    VehicleStatus,
)
from services.estimator.backlog import BacklogDetector
from services.estimator.config import (
    ALTIMETERS,
    COVARIANCE_HZ,
    EstimatorConfig,
    EstimatorConfigError,
    build_estimator_config,
    describe_params,
    load_file,
    parse_param_assignments,
)
from services.estimator.convert import (
    estimator_covariance,
    estimator_state,
    feed_attitude,
    feed_baro,
    feed_clock,
    feed_gps,
    feed_imu,
    feed_local_position,
    feed_setpoint,
    feed_status,
)
from services.estimator.ekf import EkfBase, make_ekf
from services.estimator.models import DT_INVALID, MODELS, REJECTED, flag_names
from services.px4.clock import Px4Clock
from services.runtime import ConfigError, Service, add_runtime_args, build_config, mono_s, now_us


class EstimatorNode:
    """The filter wired to a Service (callbacks, publisher, watchdog)."""

    def __init__(self, svc: Service, conf: EstimatorConfig) -> None:
        self.svc = svc
        self.conf = conf
        self.ekf: EkfBase = make_ekf(conf.model, conf.params)
        self.lock = threading.Lock()
        self.pub = svc.publisher(keys.ESTIMATOR_STATE, congestion_control=zenoh.CongestionControl.DROP)
        self.pub_cov = (svc.publisher(keys.ESTIMATOR_COVARIANCE, congestion_control=zenoh.CongestionControl.DROP)
                        if conf.publish_covariance else None)
        self._cov_next_us = 0  # the IMU time (PX4's) the next covariance is due at
        self.imu_key = svc.key(keys.IMU)
        self.alt_topic = keys.LOCAL_POSITION if conf.altimeter == "local_position" else keys.BARO
        self.alt_key = svc.key(self.alt_topic)
        self.last_imu_mono: float | None = None
        self.clock = Px4Clock()
        self.backlog = BacklogDetector()
        self._behind_since: float | None = None  # withholding estimates of a backlog since (our clock)
        self.setpoint_holder = ""  # the source whose setpoints the bridge sends (VehicleStatus)
        self.n = {"imu_received": 0, "imu_rejected": 0, "imu_not_propagated": 0, "published": 0,
                  "withheld_backlog": 0, "setpoints_not_flown": 0,
                  "alt_received": 0, "alt_rejected": 0, "alt_invalid": 0, "gps_received": 0,
                  "setpoints_received": 0, "imu_seq_gaps": 0}
        self._imu_seq = SeqGaps()  # the bridge's numbering of the IMU samples

    def start(self) -> None:
        self.svc.subscribe(keys.IMU, self.on_imu, direct=True)  # short, never blocks: the loop's path
        if self.alt_topic is keys.LOCAL_POSITION:
            self.svc.subscribe(keys.LOCAL_POSITION, self.on_local_position)
        else:
            self.svc.subscribe(keys.BARO, self.on_baro)
        if self.conf.model == "default":
            self.svc.subscribe(keys.GPS, self.on_gps)
            self.svc.subscribe(keys.ATTITUDE, self.on_attitude)
            self.svc.subscribe(keys.VEHICLE_STATUS, self.on_status)
            self.svc.subscribe(keys.ATTITUDE_SETPOINT, self.on_setpoint)
        self.svc.spawn(self.watchdog, name="watchdog")
        self.svc.set_state("degraded", "initialising: waiting for IMU and altimeter")
        self.svc.log.info("estimating", extra={"fields": {"model": self.conf.model, "altimeter": self.conf.altimeter,
                                                          "imu": self.imu_key, "alt": self.alt_key}})

    # --- callbacks (Zenoh threads) --------------------------------------------------------

    def on_imu(self, m: ImuSample) -> None:
        with self.lock:
            self.n["imu_received"] += 1
            self.n["imu_seq_gaps"] += self._imu_seq.update(m.seq)  # lost between the bridge and us
            self.last_imu_mono = mono_s()
            feed_clock(self.clock, m)
            flags = feed_imu(self.ekf, m)
            if flags & (REJECTED | DT_INVALID):
                if flags & REJECTED:
                    self.n["imu_rejected"] += 1
                    self.svc.count_rejection(self.imu_key, ",".join(flag_names(flags & REJECTED)))
                else:
                    self.n["imu_not_propagated"] += 1
                return  # this sample was not used: nothing new to publish
            lag = self.backlog.lag_s(now_us(), m.rx_us)
            if lag > self.conf.max_backlog_s:
                # a sample queued while we were stalled: filter it, but an estimate this old must
                # not drive a setpoint now (the controller rides through until we have caught up)
                self.n["withheld_backlog"] += 1
                if self._behind_since is None:
                    self._behind_since = mono_s()
                    self.svc.log.warning("behind real time by %.0f ms (stalled?): filtering the backlog, "
                                         "publishing again once caught up", lag * 1000)
                return
            if self._behind_since is not None:
                self.svc.log.info("caught up after %.0f ms", (mono_s() - self._behind_since) * 1000)
                self._behind_since = None
            self.pub.put(estimator_state(self.ekf, m.t_us, self.conf.altimeter, m.rx_us, m.pub_us))
            self.n["published"] += 1
            if self.pub_cov is not None and not 0 < self._cov_next_us - m.t_us < 1_000_000:
                # due (or PX4's clock jumped back): after the estimate, so it never delays it
                self._cov_next_us = m.t_us + int(1e6 / COVARIANCE_HZ)
                self.pub_cov.put(estimator_covariance(self.ekf, m.t_us))

    def _alt(self, flags: int | None) -> None:
        self.n["alt_received"] += 1
        if flags is None:
            self.n["alt_invalid"] += 1
        elif flags & REJECTED:
            self.n["alt_rejected"] += 1
            self.svc.count_rejection(self.alt_key, ",".join(flag_names(flags)))

    def on_local_position(self, m: LocalPosition) -> None:
        with self.lock:
            self._alt(feed_local_position(self.ekf, m))

    def on_baro(self, m: BaroAltitude) -> None:
        with self.lock:
            self._alt(feed_baro(self.ekf, m))

    def on_gps(self, m: GpsSample) -> None:
        with self.lock:
            self.n["gps_received"] += 1
            feed_gps(self.ekf, m)

    def on_attitude(self, m: Px4Attitude) -> None:
        with self.lock:
            feed_attitude(self.ekf, m)

    def on_status(self, m: VehicleStatus) -> None:
        with self.lock:
            feed_status(self.ekf, m)
            self.setpoint_holder = m.setpoint_holder

    def on_setpoint(self, m: AttitudeSetpoint) -> None:
        with self.lock:
            self.n["setpoints_received"] += 1
            if self.setpoint_holder and m.source != self.setpoint_holder:
                # the bridge's gate refuses setpoints of any source but the holder: the vehicle does
                # not fly these, so the thrust model must not take them either
                self.n["setpoints_not_flown"] += 1
                return
            feed_setpoint(self.ekf, m, self.clock)

    # --- watchdog ---------------------------------------------------------------------------

    def watchdog(self) -> None:
        while not self.svc.wait(0.2):
            with self.lock:
                h = self.ekf.health()
                hz = self.ekf.horizontal.health() if self.ekf.horizontal is not None else None
                n = dict(self.n)
                last = self.last_imu_mono
            # a new dict swapped in whole: the runtime's health thread copies it concurrently
            c = dict(self.svc.counters)
            c.update({k: float(v) for k, v in n.items()})
            c.update({"initialised": float(h["initialised"]), "imu_steps": float(h["imu_steps"]),
                      "accel_skipped": float(h["accel_skipped"]), "alt_updates": float(h["alt_updates"]),
                      "alt_resets": float(h["alt_resets"]), "imu_gaps": float(h["imu_gaps"]),
                      "imu_short_gaps": float(h["imu_short_gaps"]),
                      "gap_reinits": float(h["gap_reinits"]), "clock_resets": float(h["clock_resets"]),
                      "diverged": float(h["diverged"])})
            for k, v in h["gated"].items():
                c[f"gated_{k}"] = float(v)
            if hz is not None:  # the horizontal channel (HorizontalHealth)
                c.update({"horizontal_valid": float(hz["valid"]), "horizontal_gps_fused": float(hz["gps_fused"]),
                          "horizontal_gps_resets": float(hz["gps_resets"]),
                          "horizontal_coasting_s": float(hz["coasting_s"]),
                          "horizontal_pos_std_m": float(hz["pos_std_m"])})
                for k, v in hz["gps_rejected"].items():
                    c[f"horizontal_gps_rejected_{k}"] = float(v)
            self.svc.counters = c
            age = None if last is None else mono_s() - last
            if age is None:
                self.svc.set_state("degraded", "no IMU yet")
            elif age > self.conf.imu_timeout_s:
                self.svc.set_state("degraded", f"no IMU for {age:.1f} s")
            elif not h["healthy"]:
                self.svc.set_state("degraded", str(h["reason"]))
            else:
                self.svc.set_state("running", "")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="flightstack estimator",
        description="The EKF: IMU + altimeter -> roll, pitch, yaw rate, z, vz (EstimatorState at the IMU rate). "
                    "Subscribes uav/<v>/sensors/imu and the altimeter (sensors/local_position or sensors/baro), "
                    "publishes uav/<v>/estimator/state.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="models:\n  default  drag-model attitude with GPS velocity, thrust-model vertical channel with baro\n"
               "           and GPS altitude, biases, Joseph form, chi-square gates, resets\n"
               "  seed     the original design's EKF, as the reference\n\n"
               "examples:\n  flightstack estimator\n  flightstack estimator --model seed --altimeter baro\n"
               "  flightstack estimator --config est.toml --param accel_meas_m_s2=0.2\n"
               "  flightstack estimator --print-config     # every parameter with its value, then exit",
    )
    g = p.add_argument_group("estimator")
    g.add_argument("--model", choices=MODELS, help="filter model (default: default)")
    g.add_argument("--altimeter", choices=ALTIMETERS,
                   help="altimeter: baro (the raw barometer, HIGHRES_IMU.pressure_alt; default) or local_position "
                        "(PX4's EKF2 height, which wanders ~0.5 m on PX4 SIH)")
    g.add_argument("--config", metavar="FILE",
                   help="TOML, YAML or JSON file: model, altimeter, [params], [params.<model>]")
    g.add_argument("--param", action="append", metavar="NAME=VALUE",
                   help="override one filter parameter (repeatable); see --print-config for the names")
    g.add_argument("--imu-timeout", type=float, metavar="S", help="report degraded after S s without IMU (0.5)")
    g.add_argument("--print-config", action="store_true", help="print the resolved configuration and exit")
    add_runtime_args(p)
    return p


def resolve(args: argparse.Namespace) -> EstimatorConfig:
    data = load_file(args.config) if args.config else None
    return build_estimator_config(data, model=args.model, altimeter=args.altimeter,
                                  params=parse_param_assignments(args.param), imu_timeout_s=args.imu_timeout)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        conf = resolve(args)
        runtime = build_config("estimator", args)
    except (EstimatorConfigError, ConfigError) as exc:
        print(f"estimator: {exc}", file=sys.stderr)
        return 2
    if args.print_config:
        print(json.dumps({"model": conf.model, "altimeter": conf.altimeter, "imu_timeout_s": conf.imu_timeout_s,
                          "vehicle": runtime.vehicle}))
        print(describe_params(conf.params))
        return 0
    with Service("estimator", runtime) as svc:
        node = EstimatorNode(svc, conf)
        node.start()
        svc.run_forever()
    return 0
