"""Benchmark of services/px4_bridge: throughput, loss, CPU and added latency at PX4 SITL rates.

A scripted PX4 peer (harness/px4_peer.py, real UDP) streams what the bridge asks for —
HIGHRES_IMU at 250 Hz, LOCAL_POSITION_NED / ATTITUDE_QUATERNION / ATTITUDE at 50 Hz,
ALTITUDE 20 Hz, EXTENDED_SYS_STATE and SYS_STATUS 5 Hz, HEARTBEAT 1 Hz — into a real bridge
process; a real Zenoh subscriber in this process receives every key. Prints one JSON document.

    python bench/bench_bridge.py [--duration-s 15]

Measured in the same run:
- loss: every HIGHRES_IMU / LOCAL_POSITION_NED / ATTITUDE_QUATERNION sent in the window must
  arrive as its Zenoh sample (matched by PX4 sample time);
- CPU: the bridge process's utime+stime over the window (/proc), beside the same process idle
  (link up, no streams) as the baseline;
- added latency: inside the bridge (``--instrument-latency``), from the kernel's receive timestamp
  of the datagram (SO_TIMESTAMPNS) to the return of the Zenoh put of its sample; beside it, the
  cost of pymavlink's parse_buffer alone on the same datagrams in this process, and the
  end-to-end peer sendto -> Zenoh subscriber callback beside a raw UDP one-way baseline.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import signal
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from harness.processes import ServiceProcess, client, free_port_base, free_udp_port, stack_env, wait_until  # noqa: E402
from harness.px4_peer import Px4Peer  # noqa: E402
from schemas import keys  # noqa: E402
from services.px4 import mavlink as mav  # noqa: E402

TARGETS = {"cpu_pct_max": 20.0, "latency_median_us_max": 150.0, "latency_p99_us_max": 500.0}


def pct(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    s = sorted(values)
    return s[min(len(s) - 1, max(0, round(q / 100 * (len(s) - 1))))]


def summary_us(ns: list[int]) -> dict:
    us = [v / 1000 for v in ns]
    return {"n": len(us), "median_us": round(pct(us, 50), 1), "p90_us": round(pct(us, 90), 1),
            "p99_us": round(pct(us, 99), 1), "max_us": round(max(us), 1) if us else None}


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def measure_cpu(pid: int, seconds: float) -> float:
    c0, t0 = cpu_seconds(pid), time.monotonic()
    time.sleep(seconds)
    return 100.0 * (cpu_seconds(pid) - c0) / (time.monotonic() - t0)


def parse_alone(n: int = 3000) -> dict:
    """pymavlink parse_buffer on the same kind of datagrams, one at a time, in this process."""
    enc = mav.MAVLink(None, 1, 1)
    bufs = [enc.highres_imu_encode(1_000_000 + 4000 * i, -0.03, 0.07, -9.82, 0.01, -0.01, 0.005, 0.2, 0.0, 0.4,
                                   955.8, 0.0, 489.8, 25.0, 0x1A3F, 0).pack(enc) for i in range(n)]
    dec = mav.MAVLink(None, 245, 190)
    dec.robust_parsing = True
    ns = []
    for b in bufs:
        t = time.perf_counter_ns()
        dec.parse_buffer(b)
        ns.append(time.perf_counter_ns() - t)
    return summary_us(ns[200:])


def udp_one_way_baseline(n: int = 2000, hz: float = 250.0) -> dict:
    """Raw UDP loopback one-way (sender thread -> receiver thread, wall clock), the floor under
    the end-to-end figure."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(1.0)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    lat: list[int] = []

    def recv() -> None:
        for _ in range(n):
            try:
                data = rx.recv(64)
            except TimeoutError:
                return
            lat.append(time.time_ns() - int.from_bytes(data[:8], "little"))

    t = threading.Thread(target=recv)
    t.start()
    nxt = time.monotonic()
    for _ in range(n):
        tx.sendto(time.time_ns().to_bytes(8, "little") + b"x" * 60, rx.getsockname())
        nxt += 1.0 / hz
        time.sleep(max(0.0, nxt - time.monotonic()))
    t.join()
    rx.close()
    tx.close()
    return summary_us(lat[100:])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration-s", type=float, default=15.0, help="measurement window (default 15)")
    args = ap.parse_args(argv)

    base = free_port_base()
    bport = free_udp_port()
    env = stack_env(base, FLIGHTSTACK_LOG_LEVEL="WARNING")
    instr = Path(tempfile.mkdtemp(prefix="bench_bridge_")) / "latency.json"
    bridge = ServiceProcess.module("services.px4_bridge", "--mavlink", f"udpin:127.0.0.1:{bport}",
                                   "--instrument-latency", str(instr), env=env)
    doc: dict = {"bench": "px4_bridge", "duration_s": args.duration_s, "targets": TARGETS}
    peer = None
    c = client(base)
    try:
        with c:
            imu_rx: dict[int, int] = {}
            counts = {"imu": 0, "local_position": 0, "attitude": 0, "baro": 0, "vehicle_status": 0}
            lp_rx: set[int] = set()
            att_rx: set[int] = set()
            imu_seq: list[int] = []
            status: list = []

            def on_imu(m):
                imu_rx[m.t_us] = time.time_ns()
                imu_seq.append(m.seq)
                counts["imu"] += 1

            def on_lp(m):
                lp_rx.add(m.t_us)
                counts["local_position"] += 1

            def on_att(m):
                att_rx.add(m.t_us)
                counts["attitude"] += 1

            c.subscribe(keys.IMU, on_imu)
            c.subscribe(keys.LOCAL_POSITION, on_lp)
            c.subscribe(keys.ATTITUDE, on_att)
            c.subscribe(keys.BARO, lambda m: counts.__setitem__("baro", counts["baro"] + 1))
            c.subscribe(keys.VEHICLE_STATUS, status.append)

            # baseline: the bridge running, idle (no autopilot yet)
            time.sleep(2.0)
            doc["cpu_idle_pct"] = round(measure_cpu(bridge.proc.pid, 3.0), 2)

            peer = Px4Peer(bport).start()
            wait_until(lambda: peer.rates["HIGHRES_IMU"] == 250.0 and peer.rates["LOCAL_POSITION_NED"] == 50.0, 20,
                       "the bridge's stream-rate requests")
            wait_until(lambda: status and status[-1].link_up, 10, "link up")
            time.sleep(2.0)  # warm-up
            peer.sent_log.clear()
            peer.log_sends = True
            c0, w0 = cpu_seconds(bridge.proc.pid), time.monotonic()
            time.sleep(args.duration_s)
            peer.log_sends = False
            cpu = 100.0 * (cpu_seconds(bridge.proc.pid) - c0) / (time.monotonic() - w0)
            time.sleep(1.0)  # let the last samples arrive
            sent = {k: list(v) for k, v in peer.sent_log.items()}

            imu_sent = sent.get("HIGHRES_IMU", [])
            lost_imu = [t for t, _ in imu_sent if t not in imu_rx]
            lost_lp = [t for t, _ in sent.get("LOCAL_POSITION_NED", []) if (t // 1000) * 1000 not in lp_rx]
            lost_att = [t for t, _ in sent.get("ATTITUDE_QUATERNION", []) if (t // 1000) * 1000 not in att_rx]
            e2e = [imu_rx[t] - ns for t, ns in imu_sent if t in imu_rx]
            seq_gaps = sum(b - a - 1 for a, b in itertools.pairwise(imu_seq) if b > a + 1)
            st = status[-1] if status else None
            doc["throughput"] = {
                "messages_sent_in_window": {k: len(v) for k, v in sent.items()},
                "highres_imu_rate_hz": round(len(imu_sent) / args.duration_s, 1),
                "total_rate_hz": round(sum(len(v) for v in sent.values()) / args.duration_s, 1),
                "lost": {"HIGHRES_IMU": len(lost_imu), "LOCAL_POSITION_NED": len(lost_lp),
                         "ATTITUDE_QUATERNION": len(lost_att)},
                "zenoh_imu_seq_gaps": seq_gaps,
                "mavlink_seq_gaps_seen_by_bridge": st.link.seq_gaps if st else None,
                "bridge_parse_errors": st.link.parse_errors if st else None,
            }
            doc["cpu_pct_of_one_core"] = round(cpu, 2)
            doc["end_to_end_peer_sendto_to_subscriber"] = summary_us(e2e)
    finally:
        if peer is not None:
            peer.stop()
        bridge.signal(signal.SIGTERM)
        bridge.stop()

    lat = json.loads(instr.read_text()) if instr.exists() else {}
    k = lat.get("kernel_to_published_ns", {})
    r = lat.get("recv_to_published_ns", {})
    # drop the first 1000 IMU samples (start-up, JIT-less warm caches)
    imu_k = k.get("HIGHRES_IMU", [])[1000:]
    doc["added_latency_in_bridge"] = {
        "method": "kernel SO_TIMESTAMPNS of the datagram -> return of the Zenoh put of its sample, wall clock, "
                  "recorded inside the bridge (--instrument-latency)",
        "HIGHRES_IMU": summary_us(imu_k),
        "LOCAL_POSITION_NED": summary_us(k.get("LOCAL_POSITION_NED", [])[100:]),
        "ATTITUDE_QUATERNION": summary_us(k.get("ATTITUDE_QUATERNION", [])[100:]),
        "HIGHRES_IMU_from_recv_return": summary_us(r.get("HIGHRES_IMU", [])[1000:]),
        "bridge_receive_path_per_datagram": summary_us(lat.get("receive_path_ns", [])[1000:]),
    }
    doc["baselines"] = {
        "pymavlink_parse_buffer_alone": parse_alone(),
        "raw_udp_one_way_loopback": udp_one_way_baseline(),
    }
    e2e_med = doc.get("end_to_end_peer_sendto_to_subscriber", {}).get("median_us")
    if e2e_med is not None:
        doc["end_to_end_minus_raw_udp_median_us"] = round(e2e_med - doc["baselines"]["raw_udp_one_way_loopback"][
            "median_us"], 1)
    lost_total = sum(doc.get("throughput", {}).get("lost", {}).values()) if "throughput" in doc else None
    med = doc["added_latency_in_bridge"]["HIGHRES_IMU"]["median_us"]
    p99 = doc["added_latency_in_bridge"]["HIGHRES_IMU"]["p99_us"]
    doc["pass"] = {
        "no_message_lost": lost_total == 0 and doc["throughput"]["zenoh_imu_seq_gaps"] == 0,
        "highres_imu_at_250_hz": doc.get("throughput", {}).get("highres_imu_rate_hz", 0) >= 240,
        "cpu_le_20_pct": doc.get("cpu_pct_of_one_core", 1e9) <= TARGETS["cpu_pct_max"],
        "latency_median_le_150_us": med <= TARGETS["latency_median_us_max"],
        "latency_p99_le_500_us": p99 <= TARGETS["latency_p99_us_max"],
    }
    doc["all_pass"] = all(doc["pass"].values())
    print(json.dumps(doc, indent=2))
    return 0 if doc["all_pass"] else 1


if __name__ == "__main__":
    sys.exit(main())
