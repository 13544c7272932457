"""``flightstack recorder``: every key of a vehicle to an MCAP file.

Samples are queued by the Zenoh callback and written by one writer thread, so a slow disk never
stalls Zenoh; on SIGTERM the queue is drained and the file finished (summary and index
written), so nothing received is lost.
"""

from __future__ import annotations

import argparse
import queue
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from schemas import keys
from services import __version__
from services.recorder.mcap_sink import McapSink
from services.runtime import ConfigError, RuntimeConfig, Service, add_runtime_args, build_config


@dataclass
class RecorderConfig:
    runtime: RuntimeConfig
    output: Path
    all_vehicles: bool = False


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="flightstack recorder",
        description="Record every Zenoh key of a vehicle (uav/<vehicle>/**) to an MCAP file with the "
        "JSON Schema of each message, so Foxglove shows named fields.",
    )
    p.add_argument("--output", type=Path,
                   help="MCAP file to write (default flights/<UTC time>/recording.mcap)")
    p.add_argument("--all-vehicles", action="store_true", help="record uav/** instead of one vehicle")
    add_runtime_args(p)
    return p


def run(conf: RecorderConfig) -> int:
    """0 when the recording was written and closed; 1 when writing failed; 2 when the file
    cannot be created."""
    try:
        sink = McapSink(conf.output, metadata={"vehicle": conf.runtime.vehicle, "version": __version__})
    except OSError as exc:
        print(f"recorder: cannot create {conf.output}: {exc}", file=sys.stderr)
        return 2
    failures: list[Exception] = []
    with Service("recorder", conf.runtime) as svc:
        pending: queue.SimpleQueue[tuple[str, bytes, int] | None] = queue.SimpleQueue()

        def writer() -> None:
            try:
                while True:
                    item = pending.get()
                    if item is None:
                        return
                    if not sink.write(*item):
                        svc.count_rejection(item[0], "not a known key or not decodable")
                    # what waits to be written: a queue that keeps growing is a writer slower
                    # than the mesh (memory grows, the file lags; SIGTERM still drains it all)
                    depth = pending.qsize()
                    svc.counters["written"] = sink.written
                    svc.counters["queued"] = depth
                    if depth > svc.counters["queued_max"]:
                        svc.counters["queued_max"] = depth
            except Exception as exc:  # a full disk, most likely: the service stops and says so
                failures.append(exc)
                raise

        def finish() -> None:
            # Stop receiving first, then drain what is queued, then close the file.
            sub.undeclare()
            pending.put(None)
            writer_thread.join()
            try:
                sink.close()
            except OSError as exc:
                failures.append(exc)
                svc.log.error("could not finish %s: %s", conf.output, exc)
                return
            svc.log.info("recording closed", extra={"fields": {"path": str(conf.output),
                                                                "messages": sink.written}})

        svc.counters.update(written=0, queued=0, queued_max=0)  # every key before the health thread copies
        writer_thread = svc.spawn(writer, "writer")
        pattern = f"{keys.ROOT}/**" if conf.all_vehicles else keys.all_keys(svc.vehicle)
        sub = svc.subscribe_raw(pattern, lambda k, b, t: pending.put((k, b, t)))
        svc.on_stop(finish)
        svc.log.info("recording", extra={"fields": {"path": str(conf.output), "keys": pattern,
                                                    "mmap_threshold_fixed": svc.mmap_fixed}})
        svc.run_forever()
    return 1 if failures else 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    output = args.output or Path("flights") / time.strftime("%Y%m%dT%H%M%SZ", time.gmtime()) / "recording.mcap"
    try:
        runtime = build_config("recorder", args)
    except ConfigError as exc:
        print(f"recorder: {exc}", file=sys.stderr)
        return 2
    return run(RecorderConfig(runtime=runtime, output=output, all_vehicles=args.all_vehicles))
