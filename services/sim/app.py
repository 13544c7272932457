"""``python -m services.sim``: the SITL plant + emulated PX4 in real time.

Speaks MAVLink v2 over UDP exactly where PX4 SITL instance i does on its API link (binds
14580+i, sends to 14540+i, sysid i+1, compid 1), runs the physics at a fixed step on a
deadline schedule (no drift, no lockstep), and publishes the ground truth on Zenoh
(``uav/<vehicle>/sim/ground_truth``, 100 Hz, ``t_us`` on the same sim boot clock as
HIGHRES_IMU.time_usec).
"""

from __future__ import annotations

import argparse
import dataclasses
import errno
import math
import os
import select
import socket
import sys
import time
from dataclasses import dataclass, field

from schemas import keys
from services.px4 import mavlink as mav
from services.px4.sitl import (
    API_PX4_PORT_BASE,
    API_REMOTE_PORT_BASE,
    API_REMOTE_SHARED_PORT,
    api_port_px4,
    api_port_remote,
)
from services.runtime import RuntimeConfig, Service, add_runtime_args, build_config
from services.sim.batch import truth_message
from services.sim.core import SimCore
from services.sim.mavlink_link import STREAMS, MavlinkLink
from services.sim.params import SimParams, describe


@dataclass
class SimConfig:
    """Everything the real-time sim needs (units in the names)."""

    instance: int = 0
    bind_host: str = "0.0.0.0"
    bind_port: int = api_port_px4(0)
    target_host: str = "127.0.0.1"
    target_port: int = api_port_remote(0)
    sysid: int = 1
    compid: int = 1
    seed: int = 0
    noise: float = 1.0
    truth_hz: float = 100.0
    highres_imu_hz: float = 50.0  # default HIGHRES_IMU stream rate before SET_MESSAGE_INTERVAL
    # beyond this lag the sim clock slips instead of bursting: PX4 SITL's SIH never catches up
    # after a stall (sih.cpp lockstep_loop: sleep_time = max(0, ...)), its clock falls behind, so
    # a stalled host shows PX4 a pause, not 100 ms of physics with nobody answering
    max_catchup_s: float = 0.004
    params: SimParams = field(default_factory=SimParams)
    runtime: RuntimeConfig | None = None
    # an autopilot that signs (MAVLink 2 signing): signs what it sends, drops what is not signed
    # with this secret; None: unsigned, as PX4 v1.17 SITL
    signing_key: bytes | None = None


_SIM_DEFAULTS = {f.name: f.default for f in dataclasses.fields(SimConfig) if f.default is not dataclasses.MISSING}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m services.sim",
        description=(
            "SITL plant + emulated PX4 autopilot. A 6-DOF quadrotor (PX4 SIH defaults) behind an "
            "autopilot that speaks MAVLink v2 over UDP like PX4 SITL's API link: instance i binds "
            "UDP 14580+i, sends to 14540+i, sysid i+1, compid 1. Ground truth goes to Zenoh key "
            "uav/<vehicle>/sim/ground_truth."
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=(
            "parameter file (--params, TOML, YAML or JSON): any SimParams field at top level, PX4 "
            "parameters by name at top level or in a [px4] table, e.g.\n"
            "  mass_kg = 1.2\n  imu_hz = 500\n  [px4]\n  COM_OF_LOSS_T = 0.5\n"
            "Use --list-params to print every parameter with its default and unit.\n\n"
            "examples:\n"
            "  python -m services.sim                       instance 0: binds 14580, sends to 14540\n"
            "  python -m services.sim --instance 1          binds 14581, sends to 14541, sysid 2\n"
            "  python -m services.sim --boot-arming-delay-s 0.5 --seed 3 --noise 0.5"
        ),
    )
    sim, plant = _SIM_DEFAULTS, SimParams()  # every default shown below is theirs
    g = p.add_argument_group("MAVLink link (PX4 SITL API link)")
    g.add_argument("--instance", type=int, default=0,
                   help=f"PX4 SITL instance i (ports {API_PX4_PORT_BASE}+i / {API_REMOTE_PORT_BASE}+i, sysid i+1)")
    g.add_argument("--mavlink-bind-port", type=int,
                   help=f"UDP port the autopilot listens on (default {API_PX4_PORT_BASE}+i)")
    g.add_argument("--mavlink-target-port", type=int,
                   help=f"UDP port it sends to (default {API_REMOTE_PORT_BASE}+i; {API_REMOTE_SHARED_PORT} above "
                        "instance 9, as PX4)")
    g.add_argument("--mavlink-host", default="127.0.0.1", help="host it sends to (default 127.0.0.1)")
    g.add_argument("--mavlink-bind-host", default="0.0.0.0", help="address it binds (default 0.0.0.0, as PX4)")
    g.add_argument("--sysid", type=int, help="MAVLink system id (default i+1)")
    g.add_argument("--mavlink-signing-key", metavar="FILE",
                   help="behave as an autopilot with MAVLink 2 signing on: sign everything, drop what is not "
                        "signed with this secret (64 hex digits or a passphrase); default unsigned, as PX4 SITL")
    s = p.add_argument_group("simulation")
    s.add_argument("--seed", type=int, default=sim["seed"],
                   help=f"random seed (noise, biases, gusts); default {sim['seed']}")
    s.add_argument("--noise", type=float, default=sim["noise"],
                   help=f"scale of every sensor noise/drift (0 = ideal: a barometer that never changes, which "
                        f"the bridge drops as stuck, so the estimator waits for an altimeter); "
                        f"default {sim['noise']:g}")
    s.add_argument("--params", metavar="FILE", help="TOML, YAML or JSON file overriding any parameter (see below)")
    s.add_argument("--physics-hz", type=float, help=f"fixed physics step rate, Hz (default {plant.physics_hz:g})")
    s.add_argument("--imu-hz", type=float,
                   help=f"IMU sample rate, Hz (default {plant.imu_hz:g}, up to the physics rate); "
                        "also the fastest HIGHRES_IMU rate")
    s.add_argument("--highres-imu-hz", type=float, default=sim["highres_imu_hz"],
                   help="HIGHRES_IMU stream rate before any SET_MESSAGE_INTERVAL, Hz "
                        f"(default {sim['highres_imu_hz']:g}, PX4 ~47)")
    s.add_argument("--truth-hz", type=float, default=sim["truth_hz"],
                   help=f"GroundTruth rate on Zenoh, Hz (default {sim['truth_hz']:g})")
    s.add_argument("--boot-arming-delay-s", type=float,
                   help="seconds after boot during which arming is refused with 'Preflight Fail: heading "
                        f"estimate not stable' (default {plant.boot_arming_delay_s:g}, as PX4 SITL)")
    s.add_argument("--list-params", action="store_true", help="print every parameter with default and unit, exit")
    add_runtime_args(p)
    return p


def make_config(args: argparse.Namespace) -> SimConfig:
    params = SimParams.from_file(args.params) if args.params else SimParams()
    over = {}
    if args.physics_hz is not None:
        over["physics_hz"] = args.physics_hz
    if args.imu_hz is not None:
        over["imu_hz"] = args.imu_hz
    if args.boot_arming_delay_s is not None:
        over["boot_arming_delay_s"] = args.boot_arming_delay_s
    if over:
        params = params.replace(**over)
    i = args.instance
    if not 0 <= i <= 254:
        raise ValueError(f"--instance {i} must be within 0..254")
    for name in ("noise", "truth_hz", "highres_imu_hz"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"--{name.replace('_', '-')} must be finite and >= 0")
    conf = SimConfig(
        instance=i,
        bind_host=args.mavlink_bind_host,
        bind_port=args.mavlink_bind_port if args.mavlink_bind_port is not None else api_port_px4(i),
        target_host=args.mavlink_host,
        target_port=args.mavlink_target_port if args.mavlink_target_port is not None else api_port_remote(i),
        sysid=args.sysid if args.sysid is not None else i + 1,
        seed=args.seed,
        noise=args.noise,
        truth_hz=args.truth_hz,
        highres_imu_hz=args.highres_imu_hz,
        params=params,
        signing_key=mav.load_signing_key(args.mavlink_signing_key) if args.mavlink_signing_key else None,
    )
    for port in (conf.bind_port, conf.target_port):
        if not 1 <= port <= 65535:
            raise ValueError(f"UDP port {port} out of range")
    if not 1 <= conf.sysid <= 255:
        raise ValueError(f"sysid {conf.sysid} must be within 1..255")
    return conf


class RealTimeSim:
    """The deadline-scheduled loop: physics step k happens at wall time t0 + k/physics_hz."""

    def __init__(self, conf: SimConfig, counters: dict, publish_truth=None) -> None:
        self.conf = conf
        self.counters = counters
        self.core = SimCore(conf.params, seed=conf.seed, noise=conf.noise)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((conf.bind_host, conf.bind_port))
        self.sock.setblocking(False)
        core = self.core

        def on_truth(t_us: int) -> None:
            if publish_truth is not None:
                publish_truth(truth_message(core, t_us))

        self.link = MavlinkLink(core, self.sock, (conf.target_host, conf.target_port), sysid=conf.sysid,
                                compid=conf.compid, counters=counters,
                                stream_hz={STREAMS[105][0]: conf.highres_imu_hz},
                                on_truth=on_truth if publish_truth is not None else None, truth_hz=conf.truth_hz)
        if conf.signing_key is not None:
            mav.setup_signing(self.link.mav, conf.signing_key)
            mav.setup_signing(self.link.parser, conf.signing_key)
        self.wake_steps = core.base_div
        self.hz = conf.params.physics_hz

    def close(self) -> None:
        self.sock.close()

    def run(self, stopping) -> None:
        core, link, sock = self.core, self.link, self.sock
        hz = self.hz
        wake = self.wake_steps
        max_lag = max(wake, round(self.conf.max_catchup_s * hz))
        t0 = time.monotonic()
        counters = self.counters
        slips = 0
        last_stats = t0
        while not stopping():
            now = time.monotonic()
            target = int((now - t0) * hz)
            lag = target - core.steps
            if lag > max_lag:  # we were starved (suspended, overloaded): slip the clock, don't burst
                slip = lag - wake
                t0 += slip / hz
                target -= slip
                slips += 1
                counters["clock_slips"] = slips
            while core.steps + wake <= target:
                core.advance(wake)
                link.mono_s = now
                link.after_steps()
            if now - last_stats >= 1.0:
                last_stats = now
                counters["sim_time_s"] = round(core.t_us / 1e6, 3)
                counters["steps"] = core.steps
                counters["armed"] = int(core.ap.armed)
                counters["nav_state"] = core.ap.nav_state
            deadline = t0 + (core.steps + wake) / hz
            timeout = deadline - time.monotonic()
            if timeout < 0:
                timeout = 0.0
            try:
                ready, _, _ = select.select([sock], [], [], timeout)
            except InterruptedError:
                continue
            if ready:
                link.mono_s = time.monotonic()
                for _ in range(256):
                    try:
                        data, addr = sock.recvfrom(65535)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError as exc:  # ICMP port unreachable surfaces here on Linux
                        if exc.errno == errno.ECONNREFUSED:
                            counters["send_refused"] = counters.get("send_refused", 0) + 1
                            continue
                        raise
                    link.receive(data, addr)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.list_params:
        print(describe())
        return 0
    try:
        conf = make_config(args)
        conf.runtime = build_config("sim", args)  # ConfigError (a ValueError) names the setting
    except (ValueError, OSError) as exc:
        print(f"sim: {exc}", file=sys.stderr)
        return 2
    with Service("sim", conf.runtime) as svc:
        truth_pub = svc.publisher(keys.GROUND_TRUTH)
        try:
            rt = RealTimeSim(conf, svc.counters, publish_truth=truth_pub.put)
        except OSError as exc:
            svc.log.error("cannot bind UDP %s:%d: %s", conf.bind_host, conf.bind_port, exc)
            svc.stop("bind failed")
            return 2
        svc.set_state("running", f"MAVLink udp {conf.bind_host}:{conf.bind_port} -> "
                                 f"{conf.target_host}:{conf.target_port} sysid {conf.sysid}")
        svc.log.info(
            "sim running",
            extra={"fields": {"bind": f"{conf.bind_host}:{conf.bind_port}",
                              "target": f"{conf.target_host}:{conf.target_port}", "sysid": conf.sysid,
                              "physics_hz": conf.params.physics_hz, "imu_hz": conf.params.imu_hz,
                              "seed": conf.seed, "noise": conf.noise, "pid": os.getpid(),
                              "boot_arming_delay_s": conf.params.boot_arming_delay_s}},
        )
        try:
            rt.run(lambda: svc.stopping)
        finally:
            rt.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
