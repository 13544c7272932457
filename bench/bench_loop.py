"""The control loop end to end: IMU datagram in -> setpoint datagram out, per hop, beside the floor.

For each IMU rate (250 Hz and 1 kHz by default) the whole stack flies one hover as ``make sitl``
runs it (``flightstack sitl``: the project's sim as the scripted PX4 over real MAVLink/UDP, the
bridge, the estimator, the controller and the recorder, each its own process on loopback Zenoh).
The bridge traces every setpoint that answers an IMU sample (schemas.messages.LOOP_HOPS):

  bridge_in   IMU datagram received (kernel time) -> ImuSample published
  estimator   ImuSample published -> EstimatorState published   (a Zenoh hop + the filter)
  controller  EstimatorState published -> AttitudeSetpoint published   (a Zenoh hop + the control law)
  bridge_out  AttitudeSetpoint published -> SET_ATTITUDE_TARGET sent   (a Zenoh hop + the gate)
  total       IMU datagram in -> setpoint datagram out (one clock, the bridge's)

The numbers are the flight's (summary.json, ``loop_latency_us``) over the whole airborne part.
Beside them, in the same run and at the same rate, the floor: a bare UDP round trip and a bare
Zenoh round trip between two processes (the services' own session config, the same callback
style), one way = half. The loop has three Zenoh hops, so its floor is 3 x the Zenoh hop + the
work each service does (measured in-process: the EKF step and its message, the control step).
CPU per process is each service's own ``cpu_s`` (its health) over the airborne window; loss is
counted hop by hop from the services' counters (IMU published / received, estimates published /
received, setpoints sent / forwarded) and the MAVLink sequence gaps.

    python bench/bench_loop.py [--rates 250,1000] [--hold-s 20] [--rt-priority 10] [--compare-rt]
    # JSON on stdout, a table on stderr (~2 min per flight)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import zenoh  # noqa: E402

from harness.processes import free_port_base, stack_env  # noqa: E402
from schemas import keys  # noqa: E402
from schemas.codec import decode  # noqa: E402
from schemas.messages import ServiceStatus  # noqa: E402
from services.runtime import (  # noqa: E402
    Service,
    build_config,
    lifeline,
    security,
)

GOAL_P50_US, GOAL_P99_US = 350, 1000  # issue 15, at 250 Hz
LOOP = ("px4_bridge", "estimator", "controller")
SERVICES = (*LOOP, "sim", "recorder")


def pct(values: list[float], q: float) -> float:
    v = sorted(values)
    return round(v[min(len(v) - 1, int(q * len(v)))], 1) if v else float("nan")


def pace(hz: float, n: int, fn) -> None:
    period = 1.0 / hz
    nxt = time.perf_counter()
    for k in range(n):
        nxt += period
        d = nxt - time.perf_counter()
        if d > 0:
            time.sleep(d)
        fn(k)


# --- the floor: bare round trips between two processes ---------------------------------------


def udp_round_trip(hz: float, n: int) -> dict:
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    a.bind(("127.0.0.1", 0))
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b.bind(("127.0.0.1", 0))
    pid = os.fork()
    if pid == 0:  # the echo
        while True:
            d, _ = b.recvfrom(2048)
            if d == b"q":
                os._exit(0)
            b.sendto(d, a.getsockname())
    a.settimeout(1.0)
    rtt: list[float] = []

    def once(_k: int) -> None:
        t0 = time.perf_counter_ns()
        a.sendto(b"x" * 60, b.getsockname())
        try:
            a.recv(2048)
            rtt.append((time.perf_counter_ns() - t0) / 1000)
        except TimeoutError:
            pass

    pace(hz, n, once)
    a.sendto(b"q", b.getsockname())
    os.waitpid(pid, 0)
    return {"rtt_p50_us": pct(rtt, 0.5), "rtt_p99_us": pct(rtt, 0.99), "one_way_p50_us": pct(rtt, 0.5) / 2,
            "one_way_p99_us": pct(rtt, 0.99) / 2, "n": len(rtt)}


_ECHO = """
import json, sys, zenoh
conf = zenoh.Config.from_json5(sys.argv[1])
with zenoh.open(conf) as s:
    pub = s.declare_publisher(sys.argv[3])
    s.declare_subscriber(sys.argv[2], zenoh.handlers.Callback(lambda smp: pub.put(smp.payload.to_bytes()),
                                                               indirect=False))
    print("ready", flush=True)
    sys.stdin.read()
"""


def _session_conf(service: str, base: int, creds: Path | None) -> dict:
    env = stack_env(base, FLIGHTSTACK_LOG_LEVEL="WARNING")
    if creds is not None:
        env["FLIGHTSTACK_CREDENTIALS"] = str(creds)
    return build_config(service, env=env).zenoh


def zenoh_round_trip(hz: float, n: int, creds: Path | None, size: int = 1200) -> dict:
    """A session configured as the estimator's, in a child process, echoes every setpoint-keyed
    sample on the estimate's key from Zenoh's own thread (as the loop's services handle theirs);
    this process, configured as the controller's, puts at ``hz`` and times the echo. With
    ``creds``: mutual TLS and access control, as ``flightstack sitl`` flies."""
    base = free_port_base()
    ping_key, pong_key = keys.ATTITUDE_SETPOINT.key("1"), keys.ESTIMATOR_STATE.key("1")
    echo_conf = _session_conf("estimator", base, creds)
    echo_conf["connect"]["endpoints"] = []
    proc = subprocess.Popen([sys.executable, "-c", _ECHO, json.dumps(echo_conf), ping_key, pong_key],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    rtt: list[float] = []
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        conf = _session_conf("controller", base, creds)
        conf["listen"]["endpoints"] = []
        conf["connect"]["endpoints"] = echo_conf["listen"]["endpoints"]
        sent: dict[int, int] = {}
        with zenoh.open(zenoh.Config.from_json5(json.dumps(conf))) as s:
            def on_pong(smp: zenoh.Sample) -> None:
                t1 = time.perf_counter_ns()
                k = int.from_bytes(smp.payload.to_bytes()[:8], "little", signed=True)
                if k in sent:
                    rtt.append((t1 - sent.pop(k)) / 1000)

            sub = s.declare_subscriber(pong_key, zenoh.handlers.Callback(on_pong, indirect=False))
            pub = s.declare_publisher(ping_key)
            pad = b"x" * (size - 8)
            t_end = time.monotonic() + 15
            while time.monotonic() < t_end and not rtt:  # until the echo answers (links and routes up)
                sent[-1] = time.perf_counter_ns()
                pub.put((-1).to_bytes(8, "little", signed=True) + pad)
                time.sleep(0.05)
            rtt.clear()

            def once(k: int) -> None:
                sent[k] = time.perf_counter_ns()
                pub.put(k.to_bytes(8, "little", signed=True) + pad)

            pace(hz, n, once)
            time.sleep(0.3)
            sub.undeclare()
    finally:
        proc.stdin.close()
        proc.wait(5)
    return {"rtt_p50_us": pct(rtt, 0.5), "rtt_p99_us": pct(rtt, 0.99), "one_way_p50_us": pct(rtt, 0.5) / 2,
            "one_way_p99_us": pct(rtt, 0.99) / 2, "n": len(rtt), "lost": n - len(rtt), "payload_bytes": size,
            "tls": creds is not None}


def work_per_sample() -> dict:
    """What each service computes per loop sample, in-process (µs, median of 2000): the bridge's
    MAVLink parse + conversion + encoding of HIGHRES_IMU, the estimator's decoding + filter step +
    estimate + encoding, the controller's decoding + altitude law + setpoint encoding, and the
    bridge's setpoint decoding + SET_ATTITUDE_TARGET packing (the gate's checks not included)."""
    from pymavlink.dialects.v20 import common as mavlink

    from schemas.codec import decode as dec
    from schemas.codec import encode
    from schemas.frames import euler_to_quat
    from schemas.messages import AttitudeSetpoint, EstimatorState, ImuSample
    from services.controller.altitude import AltitudeController
    from services.estimator.config import build_estimator_config
    from services.estimator.convert import estimator_state, feed_imu
    from services.estimator.ekf import make_ekf
    from services.px4 import mavlink as mav
    from services.px4_bridge.mavlink.convert import ImuConverter

    conf = build_estimator_config(None)
    ekf = make_ekf(conf.model, conf.params)
    tx = mavlink.MAVLink(None, 1, 1)
    rx = mav.MAVLink(None, 255, 190)
    conv = ImuConverter()
    law = AltitudeController()
    t = 1_000_000
    out: dict[str, list[float]] = {"bridge_in_us": [], "estimator_us": [], "controller_us": [], "bridge_out_us": []}
    for i in range(3000):
        t += 4000
        datagram = tx.highres_imu_encode(t, 0.0, 0.0, -9.81, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1013.0, 0.0, 0.0, 20.0,
                                         0x1FFF).pack(tx)
        if i % 5 == 0:
            ekf.altimeter(t, 0.0, 0)
        t0 = time.perf_counter_ns()
        (m,) = rx.parse_buffer(datagram)
        imu_payload = encode(conv.convert(m, 1))
        t1 = time.perf_counter_ns()
        feed_imu(ekf, dec(ImuSample, imu_payload))
        est_payload = encode(estimator_state(ekf, t, "baro", 1, 1))
        t2 = time.perf_counter_ns()
        est = dec(EstimatorState, est_payload)
        o = law.update(-2.0, est.z_ned_m, est.vz_ned_m_s, est.roll_rad, est.pitch_rad, 0.004)
        sp_payload = encode(AttitudeSetpoint(t_us=t, q_wxyz=euler_to_quat(0.0, 0.0, 0.0), thrust=o.thrust,
                                             sample_t_us=t, source="bench"))
        t3 = time.perf_counter_ns()
        sp = dec(AttitudeSetpoint, sp_payload)
        mav.pack_set_attitude_target(tx, t // 1000, 1, 1, 0b111, sp.q_wxyz, (0.0, 0.0, 0.0), sp.thrust or 0.0,
                                     (0.0, 0.0, 0.0))
        t4 = time.perf_counter_ns()
        if i >= 1000:
            for k, (a_, b_) in zip(out, ((t0, t1), (t1, t2), (t2, t3), (t3, t4)), strict=True):
                out[k].append((b_ - a_) / 1000)
    return {k: pct(v, 0.5) for k, v in out.items()}


# --- the flight ------------------------------------------------------------------------------


class HealthLog:
    def __init__(self) -> None:
        self.samples: dict[str, list[tuple[float, ServiceStatus]]] = {}
        self.lock = threading.Lock()

    def __call__(self, sample: zenoh.Sample) -> None:
        try:
            st = decode(ServiceStatus, sample.payload.to_bytes())
        except Exception:
            return
        with self.lock:
            self.samples.setdefault(st.service, []).append((time.monotonic(), st))


def fly(rate_hz: float, hold_s: float, rt_priority: int, out: Path, creds: Path) -> dict:
    mission = out / "mission.toml"
    mission.parent.mkdir(parents=True, exist_ok=True)
    mission.write_text(f'name = "bench-loop"\n\n[[steps]]\ntakeoff = 2.0\n\n[[steps]]\nhold = {hold_s}\n\n'
                       "[[steps]]\nland = true\n")
    base = free_port_base()
    env = {**os.environ, "FLIGHTSTACK_LOOP_RT_PRIORITY": str(rt_priority)}
    cmd = [sys.executable, "-m", "services.cli", "sitl", "--output", str(out / "flight"), "--port-base", str(base),
           "--service-args", f"sim=--imu-hz {rate_hz:g}", "--service-args", f"px4_bridge=--imu-rate-hz {rate_hz:g}",
           "--service-args", f"controller=--mission {mission}", "--credentials", str(creds)]
    health = HealthLog()
    observer = build_config("observer", env={**stack_env(base, FLIGHTSTACK_LOG_LEVEL="WARNING"),
                                             "FLIGHTSTACK_CREDENTIALS": str(creds), "FLIGHTSTACK_IDENTITY": "observer"})
    with Service("bench", observer, install_signal_handlers=False) as c:
        sub = c.session.declare_subscriber(keys.health_key("1", "*"), health)  # kept: undeclared when dropped
        log = (out / "sitl.log").open("w")
        proc = subprocess.run(cmd, cwd=ROOT, env=lifeline.child_env(env), stdout=log, stderr=subprocess.STDOUT,
                              timeout=300)
        log.close()
        sub.undeclare()
    summary = json.loads((out / "flight" / "summary.json").read_text())
    lat = summary.get("loop_latency_us") or {}
    # the airborne window: while the bridge traced setpoints (its counter grows)
    bridge = health.samples.get("px4_bridge", [])
    traced = [(t, s.counters.get("loop_traced", 0.0)) for t, s in bridge]
    moving = [t for (t, n), (_, n0) in zip(traced[1:], traced, strict=False) if n > n0]
    cpu = {}
    if len(moving) >= 2:
        t0, t1 = moving[0], moving[-1]
        for svc in SERVICES:
            win = [(t, s.counters.get("cpu_s")) for t, s in health.samples.get(svc, []) if t0 <= t <= t1]
            win = [(t, c_) for t, c_ in win if c_ is not None]
            if len(win) >= 2:
                cpu[svc] = round((win[-1][1] - win[0][1]) / (win[-1][0] - win[0][0]), 3)

    def at(svc: str, t: float) -> dict:  # the service's counters in its last health at or before t
        s = [st for tt, st in health.samples.get(svc, []) if tt <= t]
        return s[-1].counters if s else {}

    loss: dict = {}
    if len(moving) >= 3:
        # each hop's receiver counts the sequence numbers it missed (its own health: no clock mixing)
        t0, t1 = moving[1], moving[-1]

        def d(svc: str, k: str) -> int:
            return int(at(svc, t1).get(k, 0) - at(svc, t0).get(k, 0))

        loss = {"window_s": round(t1 - t0, 1),
                "px4_to_bridge_mavlink_seq_gaps": d("px4_bridge", "seq_gaps"),
                "bridge_to_estimator_imu_lost": d("estimator", "imu_seq_gaps"),
                "estimator_to_controller_estimates_lost": d("controller", "estimate_seq_gaps"),
                "controller_to_bridge_setpoints_lost": d("px4_bridge", "setpoint_seq_gaps"),
                "estimates_withheld_as_backlog": d("estimator", "withheld_backlog"),
                "setpoints_rejected": d("px4_bridge", "setpoints_rejected"),
                "imu_samples": d("estimator", "imu_received"), "setpoints_traced": d("px4_bridge", "loop_traced")}
    # the hover has no step: its step checks are unjudged, every other check must hold
    checks = {k: ok for k, ok in summary.get("checks", {}).items() if k not in ("step_overshoot", "settling")}
    return {"imu_hz": rate_hz, "flight_ok": bool(checks) and all(checks.values()), "exit_code": proc.returncode,
            "failed_checks": [k for k, ok in checks.items() if not ok],
            "hover_rms_m": summary.get("hover_rms_m"), "latency_us": lat, "cpu_s_per_s": cpu, "loss": loss,
            "rt_priority": rt_priority, "summary": str(out / "flight" / "summary.json")}


def table(res: dict) -> str:
    hops = ("bridge_in", "estimator", "controller", "bridge_out", "total")
    lines = []
    for run in res["runs"]:
        hz = run["imu_hz"]
        fl = res["floor"][f"{hz:g}"]
        zh = fl["zenoh"]["one_way_p50_us"]
        rms = run["hover_rms_m"]
        lines.append(f"\n{hz:g} Hz IMU (rt priority {run['rt_priority']}; flight checks met: {run['flight_ok']} "
                     f"{run['failed_checks'] or ''}; hover RMS {'-' if rms is None else f'{rms:.3f}'} m)")
        lines.append(f"  {'hop':<11} {'p50':>7} {'p99':>7} {'max':>7}   {'floor p50':>9}  {'above floor':>11}")
        for h in hops:
            s = run["latency_us"].get(h) or {}
            floor = fl["per_hop_floor_us"].get(h)
            above = "" if floor is None or not s else f"{s['p50'] - floor:+.0f}"
            lines.append(f"  {h:<11} {s.get('p50', '-'):>7} {s.get('p99', '-'):>7} {s.get('max', '-'):>7}   "
                         f"{'' if floor is None else f'{floor:.0f}':>9}  {above:>11}")
        lines.append(f"  bare hops, same run: UDP one way {fl['udp']['one_way_p50_us']:.0f} us p50, "
                     f"Zenoh (TLS) one way {zh:.0f} us p50 / {fl['zenoh']['one_way_p99_us']:.0f} us p99, "
                     f"Zenoh (plain TCP) {fl['zenoh_plain_tcp']['one_way_p50_us']:.0f} us p50")
        lines.append(f"  CPU (s/s): {', '.join(f'{k} {v}' for k, v in run['cpu_s_per_s'].items())}")
        lines.append(f"  loss: {', '.join(f'{k} {v}' for k, v in run['loss'].items())}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rates", default="250,1000", help="IMU rates to fly, Hz (comma-separated; default 250,1000)")
    p.add_argument("--hold-s", type=float, default=20.0, help="the hover's hold, s (default 20)")
    p.add_argument("--rt-priority", type=int, default=10,
                   help="FLIGHTSTACK_LOOP_RT_PRIORITY for the flights (default 10, as make sitl flies; 0: off)")
    p.add_argument("--compare-rt", action="store_true",
                   help="also fly each rate at normal priority (FLIGHTSTACK_LOOP_RT_PRIORITY=0), for the difference")
    p.add_argument("--bare-samples", type=int, default=3000, help="round trips per bare hop (default 3000)")
    args = p.parse_args(argv)
    rates = [float(r) for r in args.rates.split(",") if r.strip()]
    work = work_per_sample()
    res: dict = {"bench": "loop", "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                                              "python": platform.python_version(), "zenoh": zenoh.__version__
                                              if hasattr(zenoh, "__version__") else ""},
                 "goals_us": {"p50": GOAL_P50_US, "p99": GOAL_P99_US, "at_imu_hz": 250},
                 "work_per_sample_us": work, "floor": {}, "runs": []}
    with tempfile.TemporaryDirectory(prefix="bench-loop-") as tmp:
        creds = security.create(Path(tmp) / "credentials")  # the flights' mesh is mutual TLS, as make sitl's
        for hz in rates:
            print(f"bench_loop: bare hops at {hz:g} Hz ...", file=sys.stderr, flush=True)
            udp = udp_round_trip(hz, args.bare_samples)
            plain = zenoh_round_trip(hz, args.bare_samples, None)
            zen = zenoh_round_trip(hz, args.bare_samples, creds)
            zh = zen["one_way_p50_us"]
            per_hop = {"bridge_in": work["bridge_in_us"], "estimator": zh + work["estimator_us"],
                       "controller": zh + work["controller_us"], "bridge_out": zh + work["bridge_out_us"]}
            per_hop["total"] = sum(per_hop.values())
            res["floor"][f"{hz:g}"] = {"udp": udp, "zenoh": zen, "zenoh_plain_tcp": plain, "per_hop_floor_us": per_hop,
                                       "note": "floor = 3 bare Zenoh hops (TLS as the flight's mesh; one way, p50) "
                                               "+ each service's work"}
            print(f"bench_loop: flying at {hz:g} Hz (hold {args.hold_s:g} s) ...", file=sys.stderr, flush=True)
            res["runs"].append(fly(hz, args.hold_s, args.rt_priority, Path(tmp) / f"{hz:g}hz", creds))
            if args.compare_rt and args.rt_priority:
                print(f"bench_loop: flying at {hz:g} Hz at normal priority ...", file=sys.stderr, flush=True)
                res["runs"].append(fly(hz, args.hold_s, 0, Path(tmp) / f"{hz:g}hz-normal", creds))
    at250 = next((r for r in res["runs"] if r["imu_hz"] == 250 and r["rt_priority"] == args.rt_priority), None)
    if at250 and at250["latency_us"]:
        tot = at250["latency_us"]["total"]
        res["goals_met"] = {"p50": tot["p50"] <= GOAL_P50_US, "p99": tot["p99"] <= GOAL_P99_US}
        res["floor_total_p50_us_at_250"] = res["floor"]["250"]["per_hop_floor_us"]["total"]
    fast = [r for r in res["runs"] if r["imu_hz"] >= 1000 and r["rt_priority"] == args.rt_priority]
    lost = ("px4_to_bridge_mavlink_seq_gaps", "bridge_to_estimator_imu_lost", "estimator_to_controller_estimates_lost",
            "controller_to_bridge_setpoints_lost", "estimates_withheld_as_backlog", "setpoints_rejected")
    res["no_loss_at_1khz"] = bool(fast) and all(r["loss"] and all(r["loss"][k] == 0 for k in lost) for r in fast)
    print(json.dumps(res, indent=2))
    print(table(res), file=sys.stderr)
    if "goals_met" in res:
        tot = at250["latency_us"]["total"]
        print(f"\ngoal at 250 Hz: p50 <= {GOAL_P50_US} us, p99 <= {GOAL_P99_US} us; measured p50 {tot['p50']} us, "
              f"p99 {tot['p99']} us; the floor here (3 bare Zenoh hops + the work) is "
              f"{res['floor_total_p50_us_at_250']:.0f} us p50. No loss at 1 kHz: {res['no_loss_at_1khz']}",
              file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
