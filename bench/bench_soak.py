"""Soak: the whole stack hovering for a long time at a high IMU rate, watched for loss and leaks.

    python bench/bench_soak.py                     # 30 min at 1 kHz IMU (the issue's soak)
    python bench/bench_soak.py --duration-s 120    # a short one

``flightstack sitl`` flies a mission of one long hover (sim at ``--imu-hz``, the bridge asking for
HIGHRES_IMU at that rate); meanwhile the resident memory (VmRSS) of every service process is
sampled every 10 s. Afterwards the recording is read back: every key's sequence numbers must be
gap-free (a gap is a message published and not recorded, or not delivered). Printed as JSON:

- ``lost_records``: per key, messages missing between the first and the last recorded, and in total;
- ``unrecorded_at_ends``: per key, messages its publisher says it sent (each service logs its
  counts as it stops: ``published {...}`` in stack.log) before the first or after the last recorded;
- ``loop_p99_us``: the loop's latency (IMU in -> setpoint out, ``px4/loop_latency``'s 1 s windows),
  median of the window p99s over the first and the last ``--window-s`` of the hover;
- ``rss_growth_mb``: per service, the lowest VmRSS of the last ``--window-s`` minus the lowest of
  the first ``--window-s`` once warmed up (after ``--warmup-s``), beside the goal (5 MB; the series
  is written to ``rss.json`` in the output folder). The
  lowest, because memory that is used and given back is no growth: the recorder's MCAP chunk
  buffer alone swings its RSS by ~10 MB every few seconds (8 MiB chunks at 1 kHz);
- the flight's own verdict (mission complete, landed and disarmed) and the recorded rates.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import msgspec

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from schemas import keys, names
from services.px4.sitl import pick_instance
from services.runtime import lifeline

SERVICES = names.SERVICES
GOAL_RSS_GROWTH_MB = 5.0


class _Seq(msgspec.Struct):
    seq: int = 0
    t_us: int = 0  # the vehicle's clock (the sim's): a stalled host slips it, it does not burst


def _ppid(pid: int) -> int:
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, IndexError, ValueError):
        return -1


def _descendants(root: int) -> list[int]:
    pids = [int(p) for p in os.listdir("/proc") if p.isdigit()]
    parent = {p: _ppid(p) for p in pids}
    out, frontier = [], {root}
    while frontier:
        frontier = {p for p, pp in parent.items() if pp in frontier}
        out += frontier
    return out


def service_pids(root: int) -> dict[str, int]:
    found = {}
    for pid in _descendants(root):
        try:
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"services.cli" in argv or any(a.endswith(b"flightstack") for a in argv):
            for name in SERVICES:
                if name.encode() in argv[1:4]:
                    found[name] = pid
    return found


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def published_counts(stack_log: Path) -> dict[str, int]:
    """Per key, the messages its publishers sent: the ``published {...}`` line each service logs
    as it stops (summed where two services publish one key)."""
    out: dict[str, int] = {}
    marker = ": published {"
    for line in stack_log.read_text(errors="replace").splitlines():
        i = line.find(marker)
        if i < 0:
            continue
        try:
            counts = json.loads(line[i + len(marker) - 1:])
        except ValueError:
            continue
        for key, n in counts.items():
            out[key] = out.get(key, 0) + int(n)
    return out


def seq_span(path: Path) -> dict[str, tuple[int, int]]:
    """Per key, the lowest and the highest sequence number recorded."""
    from mcap.reader import make_reader

    dec = msgspec.json.Decoder(_Seq)
    span: dict[str, tuple[int, int]] = {}
    with path.open("rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            q = dec.decode(message.data).seq
            lo, hi = span.get(channel.topic, (q, q))
            span[channel.topic] = (min(lo, q), max(hi, q))
    return span


def unrecorded_at_ends(published: dict[str, int], span: dict[str, tuple[int, int]]) -> dict[str, int]:
    """Per key published: messages sent before the first recorded one or after the last (a key
    published and never recorded counts whole). The recorder's own last health, published as it
    stops (after its last write), is the one message no recorder can hold: not counted."""
    out = {}
    for key, n in published.items():
        lo, hi = span.get(key, (n + 1, n))
        if key.endswith("/health/recorder"):
            n -= 1
        out[key] = (lo - 1) + max(0, n - hi)
    return out


def loop_p99_us(path: Path, vehicle: str, hold_step: str, window_s: float) -> dict[str, float | None]:
    """Median of the loop's 1 s window p99 (total) over the first and the last ``window_s`` of the
    hover (the controller's ``hold_step``, by log time)."""
    from services.recorder.mcap_sink import read_mcap

    rec = read_mcap(path, topics={keys.LOOP_LATENCY.key(vehicle), keys.CONTROLLER_STATUS.key(vehicle)})
    hold = [m.pub_us for m in rec.get(keys.CONTROLLER_STATUS.key(vehicle), []) if m.mission_step_name == hold_step]
    if not hold:
        return {"start": None, "end": None}
    t0, t1 = hold[0], hold[-1]
    lat = [(m.pub_us, m.window["total"].p99_us) for m in rec.get(keys.LOOP_LATENCY.key(vehicle), [])
           if "total" in m.window and m.window["total"].n > 0 and t0 <= m.pub_us <= t1]
    w = window_s * 1e6
    first = [p for t, p in lat if t <= t0 + w]
    last = [p for t, p in lat if t >= t1 - w]
    return {"start": statistics.median(first) if first else None, "end": statistics.median(last) if last else None}


def lost_records(path: Path) -> tuple[dict[str, int], dict[str, int], float, dict[str, float]]:
    """Per key: messages missing from the sequence numbers, and messages recorded; the
    recording's span (s, host clock); and per key the rate on the vehicle's clock (Hz: what the
    stream was asked for, whatever the host's load, since the sim slips its clock when stalled)."""
    from mcap.reader import make_reader

    seqs: dict[str, list[int]] = {}
    stamps: dict[str, list[int]] = {}  # first and last t_us per key
    dec = msgspec.json.Decoder(_Seq)
    first, last = None, 0
    with path.open("rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            head = dec.decode(message.data)
            seqs.setdefault(channel.topic, []).append(head.seq)
            if head.t_us > 0:
                span = stamps.setdefault(channel.topic, [head.t_us, head.t_us])
                span[0], span[1] = min(span[0], head.t_us), max(span[1], head.t_us)
            first = message.log_time if first is None else min(first, message.log_time)
            last = max(last, message.log_time)
    lost, count = {}, {}
    for key, s in seqs.items():
        s.sort()
        count[key] = len(s)
        # a publisher that restarts its numbering (a service restarted) starts a new run
        runs, start = [], 0
        for i in range(1, len(s)):
            if s[i] < s[i - 1]:
                runs.append(s[start:i])
                start = i
        runs.append(s[start:])
        lost[key] = sum(r[-1] - r[0] + 1 - len(set(r)) for r in runs if r)
    vehicle_hz = {k: (count[k] - 1) / ((b - a) / 1e6) for k, (a, b) in stamps.items() if b > a}
    return lost, count, (last - (first or 0)) / 1e9, vehicle_hz


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration-s", type=float, default=1800.0, help="hover this long, s (default 1800)")
    p.add_argument("--imu-hz", type=float, default=1000.0, help="IMU rate of the sim and the bridge, Hz (1000)")
    p.add_argument("--warmup-s", type=float, default=120.0,
                   help="memory growth is counted from this long into the hover, s (120)")
    p.add_argument("--window-s", type=float, default=120.0,
                   help="growth compares the lowest RSS of the first and the last window this long, s (120)")
    p.add_argument("--output", type=Path, help="flight folder (default: a temporary one)")
    p.add_argument("--port-base", type=int, default=7650, help="Zenoh loopback mesh base port (7650)")
    args = p.parse_args(argv)
    out = args.output or Path(tempfile.mkdtemp(prefix="soak-"))
    out.mkdir(parents=True, exist_ok=True)
    mission = out / "soak.yaml"
    mission.write_text(f"name: soak\nposition_hold: true\nsteps:\n  - takeoff: 3.0\n"
                       f"  - hold: {args.duration_s:g}\n  - land: true\n")
    instance = pick_instance(first=1)  # PX4 SITL instances 1-9 (never 0: a user's PX4)
    cmd = [sys.executable, "-m", "services.cli", "sitl", "--output", str(out / "flight"), "--instance", str(instance),
           "--port-base", str(args.port_base), "--timeout", str(args.duration_s + 300),
           "--service-args", f"sim=--imu-hz {args.imu_hz:g}",
           "--service-args", f"px4_bridge=--imu-rate-hz {args.imu_hz:g}",
           "--service-args", f"controller=--mission {mission}"]
    log = (out / "sitl.out").open("w")
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, text=True,
                            env=lifeline.child_env(dict(os.environ)))  # a killed bench leaves no flight behind
    samples: dict[str, list[tuple[float, float]]] = {}
    hover_t: list[float] = []

    def sample() -> None:
        while proc.poll() is None:
            for name, pid in service_pids(proc.pid).items():
                mb = rss_mb(pid)
                if mb is not None:
                    samples.setdefault(name, []).append((time.monotonic() - t0, mb))
            if not hover_t and f"hold {args.duration_s:g} s" in (out / "sitl.out").read_text():
                hover_t.append(time.monotonic() - t0)
            time.sleep(2.0)

    def stop_flight(signum: int, _frame) -> None:
        # stopped early: the flight lands and stops, and what it recorded is still judged
        print(f"soak: {signal.Signals(signum).name}: stopping the flight", file=sys.stderr)
        proc.send_signal(signal.SIGTERM)

    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, stop_flight)
    watcher = threading.Thread(target=sample, daemon=True)
    watcher.start()
    print(f"soak: {args.duration_s:g} s at {args.imu_hz:g} Hz IMU, flight in {out / 'flight'}", file=sys.stderr)
    code = proc.wait()
    watcher.join(15)
    log.close()
    summary = json.loads((out / "flight" / "summary.json").read_text())
    recording = out / "flight" / "recording.mcap"
    lost, count, flight_s, vehicle_hz = lost_records(recording)
    at_ends = unrecorded_at_ends(published_counts(out / "flight" / "stack.log"), seq_span(recording))
    p99 = loop_p99_us(recording, "1", f"hold {args.duration_s:g} s", args.window_s)
    start = (hover_t[0] if hover_t else 0.0) + args.warmup_s
    growth = {}
    for name, s in samples.items():
        warm = [(t, mb) for t, mb in s if t >= start]
        if len(warm) < 4:
            continue
        t_first, t_last = warm[0][0], warm[-1][0]
        first = min(mb for t, mb in warm if t <= t_first + args.window_s)
        last = min(mb for t, mb in warm if t >= t_last - args.window_s)
        growth[name] = round(last - first, 2)
    result = {
        "duration_s": args.duration_s,
        "imu_hz": args.imu_hz,
        "exit_code": code,
        "mission_success": summary.get("mission_success"),
        "landed_disarmed": summary.get("landed_disarmed"),
        "hover_rms_m": summary.get("hover_rms_m"),
        "records": sum(count.values()),
        # per second of the host's clock: below the asked rate when the host stalls the sim
        "records_per_key_per_s": {k: round(n / flight_s, 1) for k, n in sorted(count.items()) if n > 1000},
        # per second of the vehicle's own clock: the rate the stream ran at
        "imu_hz_vehicle_clock": round(vehicle_hz.get(keys.IMU.key("1"), 0.0), 1),
        "lost_records": {"total": sum(lost.values()), **{k: v for k, v in sorted(lost.items()) if v}},
        "unrecorded_at_ends": {"total": sum(at_ends.values()), "keys_counted": len(at_ends),
                               **{k: v for k, v in sorted(at_ends.items()) if v}},
        "loop_p99_us": p99,
        "rss_mb_end": {n: round(s[-1][1], 1) for n, s in samples.items() if s},
        "rss_growth_mb": growth,
        "goal": {"lost_records": 0, "unrecorded_at_ends": 0, "rss_growth_mb_max": GOAL_RSS_GROWTH_MB},
        "met": (sum(lost.values()) == 0 and bool(at_ends) and sum(at_ends.values()) == 0 and bool(growth)
                and max(growth.values()) <= GOAL_RSS_GROWTH_MB),
        "flight_dir": str(out / "flight"),
    }
    # the series behind rss_growth_mb, to see its shape (steps at bursts, or a slope)
    (out / "rss.json").write_text(json.dumps({"hover_start_s": hover_t[0] if hover_t else None,
                                              "samples_s_mb": samples}))
    print(json.dumps(result, indent=2))
    return 0 if result["met"] else 1


if __name__ == "__main__":
    sys.exit(main())
