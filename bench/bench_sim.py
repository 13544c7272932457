"""Speed of services/sim. Prints ONE JSON document.

(a) real-time service: CPU of the sim process (1 kHz physics, HIGHRES_IMU requested at 250 Hz by
    a plain pymavlink receiver, GroundTruth on Zenoh at 100 Hz) over ~10 s, as % of one core, from
    /proc/<pid>/stat of the child. Target <= 25 %. Peer in the same run: the same process with
    HIGHRES_IMU left at its default rate (50 Hz).
(b) batch API: real-time factor of BatchSim at 1 kHz physics (a closed-loop offboard position
    hover emitting every message) against the wall clock. Target >= 50x. Baseline in the same run:
    the bare plant integrator (no autopilot, no sensors, no messages).

    python bench/bench_sim.py [--seconds 10] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from pymavlink import mavutil  # noqa: E402

from harness.processes import ServiceProcess, free_port_base, free_udp_port, stack_env  # noqa: E402
from services.sim.batch import BatchSim  # noqa: E402
from services.sim.dynamics import Plant  # noqa: E402
from services.sim.params import SimParams  # noqa: E402

CLK_TCK = os.sysconf("SC_CLK_TCK")


def proc_cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK  # utime + stime


def realtime_cpu(seconds: float, imu_interval_us: int | None) -> dict:
    base, bind, tgt = free_port_base(), free_udp_port(), free_udp_port()
    proc = ServiceProcess.module(
        "services.sim", "--mavlink-bind-port", str(bind), "--mavlink-target-port", str(tgt),
        "--log-level", "WARNING", env=stack_env(base),
    )
    try:
        m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{tgt}", source_system=255, source_component=190,
                                       dialect="common")
        if m.wait_heartbeat(timeout=20) is None:
            raise RuntimeError("no heartbeat from the sim:\n" + proc.output())

        def send(msg):
            m.port.sendto(msg.pack(m.mav), ("127.0.0.1", bind))
            m.mav.seq = (m.mav.seq + 1) % 256

        send(m.mav.heartbeat_encode(6, 8, 0, 0, 0, 3))
        if imu_interval_us is not None:
            send(m.mav.command_long_encode(1, 1, 511, 0, 105, imu_interval_us, 0, 0, 0, 0, 0))
        warm_end = time.monotonic() + 2.0
        while time.monotonic() < warm_end:
            m.recv_match(blocking=True, timeout=0.1)
        c0, t0 = proc_cpu_s(proc.proc.pid), time.monotonic()
        n_imu = 0
        last_hb = t0
        first_imu = last_imu = None
        while time.monotonic() - t0 < seconds:
            msg = m.recv_match(blocking=True, timeout=0.2)
            if msg is not None and msg.get_type() == "HIGHRES_IMU":
                n_imu += 1
                first_imu = first_imu if first_imu is not None else msg.time_usec
                last_imu = msg.time_usec
            if time.monotonic() - last_hb > 1.0:
                last_hb = time.monotonic()
                send(m.mav.heartbeat_encode(6, 8, 0, 0, 0, 3))
        c1, t1 = proc_cpu_s(proc.proc.pid), time.monotonic()
        wall = t1 - t0
        sim_span = (last_imu - first_imu) / 1e6 if first_imu is not None and last_imu is not None else 0.0
        return {
            "cpu_pct_one_core": round(100.0 * (c1 - c0) / wall, 2),
            "wall_s": round(wall, 2),
            "highres_imu_received_hz": round(n_imu / wall, 1),
            "sim_clock_vs_wall": round(sim_span / wall, 4) if wall else None,
        }
    finally:
        proc.stop()


def batch_rtf(sim_seconds: float) -> dict:
    sim = BatchSim(seed=1, boot_arming_delay_s=0.2)
    sim.run_for(0.3)
    sim.set_position_target(0.0, 0.0, -5.0)
    sim.command("set_mode", mode="OFFBOARD")
    sim.command("arm")
    n_msgs = 0
    steps = round(sim_seconds * 1000)
    t0 = time.perf_counter()
    for _ in range(steps // 20):  # 50 Hz setpoints, every message built
        sim.set_position_target(0.0, 0.0, -5.0)
        n_msgs += len(sim.step(20))
    wall = time.perf_counter() - t0
    # the bare plant integrator (no autopilot, sensors or messages), same number of steps
    pl = Plant(SimParams())
    pl.reset(position_ned=(0, 0, -5))
    h = SimParams().hover_thrust()
    pl.set_motors(h, h, h, h)
    t1 = time.perf_counter()
    for _ in range(steps // 20):
        pl.integrate(20)
    wall_plant = time.perf_counter() - t1
    # truth-only outputs (what a study that only needs the trajectory would ask for)
    sim2 = BatchSim(seed=1, boot_arming_delay_s=0.2, outputs={"truth"})
    sim2.run_for(0.3)
    sim2.set_position_target(0.0, 0.0, -5.0)
    sim2.command("set_mode", mode="OFFBOARD")
    sim2.command("arm")
    t2 = time.perf_counter()
    for _ in range(steps // 20):
        sim2.set_position_target(0.0, 0.0, -5.0)
        sim2.step(20)
    wall_truth = time.perf_counter() - t2
    return {
        "sim_s": sim_seconds,
        "rtf": round(sim_seconds / wall, 1),
        "us_per_physics_step": round(1e6 * wall / steps, 2),
        "messages_per_sim_s": round(n_msgs / sim_seconds, 1),
        "rtf_truth_only_outputs": round(sim_seconds / wall_truth, 1),
        "baseline_plant_only_rtf": round(sim_seconds / wall_plant, 1),
        "final_z_ned_m": round(sim.truth.position_ned_m[2], 3),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="real-time measurement window (s)")
    ap.add_argument("--quick", action="store_true", help="shorter windows")
    args = ap.parse_args()
    secs = 4.0 if args.quick else args.seconds
    batch = batch_rtf(20.0 if args.quick else 60.0)
    rt = realtime_cpu(secs, 4000)
    peer = realtime_cpu(secs / 2, None)
    out = {
        "bench": "sim",
        "realtime_service": rt,
        "realtime_service_peer_default_50hz_imu": peer,
        "batch": batch,
        "targets": {
            "realtime_cpu_pct_le_25": {"value": rt["cpu_pct_one_core"], "target": 25.0,
                                       "pass": rt["cpu_pct_one_core"] <= 25.0},
            "realtime_highres_imu_ge_225_hz": {"value": rt["highres_imu_received_hz"], "target": 225.0,
                                               "pass": rt["highres_imu_received_hz"] >= 225.0},
            "batch_rtf_ge_50": {"value": batch["rtf"], "target": 50.0, "pass": batch["rtf"] >= 50.0},
            # the trajectory alone (what a batch study reads), every noise source and PX4's loops on
            "batch_rtf_truth_only_ge_150": {"value": batch["rtf_truth_only_outputs"], "target": 150.0,
                                            "pass": batch["rtf_truth_only_outputs"] >= 150.0},
        },
    }
    out["pass"] = all(t["pass"] for t in out["targets"].values())
    print(json.dumps(out, indent=2))
    return 0 if out["pass"] else 1


if __name__ == "__main__":
    sys.exit(main())
