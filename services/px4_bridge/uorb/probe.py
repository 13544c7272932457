"""Probe a real PX4 SITL's Zenoh module: start a Zenoh router, boot PX4 (its Zenoh module a client
of that router), list what PX4 publishes and subscribes (topic, type, RIHS01 hash and whether our
.msg reproduces it, rate, payload size, one decoded sample), then check that PX4 takes our
offboard stream and commands (OFFBOARD mode, arm) on its in-keys, and stop PX4.

    python -m services.px4_bridge.uorb.probe --px4-sitl /work/shared/px4-sitl/px4-sitl -i 6 --port 7466

``--px4-sitl``: a PX4 SITL build folder (bin/px4, etc/) or a px4-sitl launcher; PX4 is started
with services.px4.sitl (its Zenoh module pointed at the router).
"""

from __future__ import annotations

import argparse
import collections
import math
import sys
import threading
import time
from typing import Any

from services.px4 import modes

from .. import uorb
from ..uorb import Registry, UorbError, parse_attachment, parse_key, parse_liveliness

# PX4's own numbers, from its message definitions and the one mode table
_COMMAND = Registry.default().msgdef("VehicleCommand").constants
VEHICLE_CMD_DO_SET_MODE = _COMMAND["VEHICLE_CMD_DO_SET_MODE"]
VEHICLE_CMD_COMPONENT_ARM_DISARM = _COMMAND["VEHICLE_CMD_COMPONENT_ARM_DISARM"]
ARMING_STATE_ARMED = Registry.default().msgdef("VehicleStatus").constants["ARMING_STATE_ARMED"]


def open_router(port: int):
    import json

    import zenoh

    from services.runtime import isolated_router

    return zenoh.open(zenoh.Config.from_json5(json.dumps(isolated_router(f"tcp/127.0.0.1:{port}"))))


def start_px4(path: str, instance: int, port: int):
    from services.px4 import sitl as px4_sitl

    try:
        install = px4_sitl.find_install(path)
        return px4_sitl.start(install, instance=instance, zenoh=f"tcp/127.0.0.1:{port}")
    except px4_sitl.Px4SitlError as exc:
        raise SystemExit(f"probe: {exc}") from None


class Listener:
    """Counts and keeps the last sample of every key; collects liveliness tokens."""

    def __init__(self, session, registry: Registry):
        self.registry = registry
        self.lock = threading.Lock()
        self.count: collections.Counter[str] = collections.Counter()
        self.last: dict[str, tuple[float, bytes, bytes | None]] = {}
        self.tokens: set[str] = set()
        self.watch: dict[str, list[dict]] = collections.defaultdict(list)  # topic -> decoded samples
        self.watched: set[str] = set()
        self.clock: tuple[float, int] | None = None  # (time.monotonic(), PX4 timestamp) of the last watched sample
        self._subs = [session.declare_subscriber("0/**", self._on_sample),
                      session.liveliness().declare_subscriber("@ros2_lv/**", self._on_token, history=True)]

    def _on_sample(self, sample) -> None:
        key = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        att = sample.attachment.to_bytes() if sample.attachment is not None else None
        with self.lock:
            self.count[key] += 1
            self.last[key] = (time.monotonic(), payload, att)
        try:
            tk = parse_key(key)
        except UorbError:
            return
        if tk.topic in self.watched:
            try:
                msg = self.registry.codec(tk.type_name, tk.hash).decode(payload)
            except UorbError:
                return
            with self.lock:
                self.watch[tk.topic].append(msg)
                self.clock = (time.monotonic(), msg["timestamp"])

    def _on_token(self, sample) -> None:
        with self.lock:
            self.tokens.add(str(sample.key_expr))

    def reset_counts(self) -> None:
        with self.lock:
            self.count.clear()


def fmt_value(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ",".join(fmt_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + summary(v, 3) + " ...}"
    return str(v)


def summary(msg: dict, n: int = 7) -> str:
    return " ".join(f"{k}={fmt_value(v)}" for k, v in list(msg.items())[:n])


def discovery_table(listener: Listener, window_s: float) -> dict[str, tuple[str, str]]:
    """Print every PX4 endpoint; returns {topic: (type, hash)} of PX4's subscriptions."""
    registry = listener.registry
    with listener.lock:
        tokens = sorted(listener.tokens)
        counts = dict(listener.count)
        last = dict(listener.last)
    ins: dict[str, tuple[str, str]] = {}
    rows = []
    for tok in tokens:
        try:
            t = parse_liveliness(tok)
        except UorbError as exc:
            print(f"  ? {tok}: {exc}")
            continue
        if t.kind not in ("MP", "MS"):
            continue
        key = t.topic_key().key
        try:
            codec = registry.codec(t.type_name, t.hash)
            verdict, sample = "hash ok", ""
        except uorb.HashMismatch:
            codec, verdict, sample = None, "HASH MISMATCH", ""
        except uorb.UnknownType:
            codec, verdict, sample = None, "no .msg", ""
        size = ""
        if key in last:
            _, payload, att = last[key]
            size = str(len(payload))
            if codec is not None:
                try:
                    sample = summary(codec.decode(payload))
                except UorbError as exc:
                    sample = f"DECODE ERROR {exc}"
            if att:
                try:
                    a = parse_attachment(att)
                    sample += f"  [attachment {len(att)} B seq={a.sequence} t={a.timestamp}]"
                except UorbError:
                    sample += f"  [attachment {len(att)} B unparsed]"
        rate = counts.get(key, 0) / window_s
        if t.direction == "in":
            ins[t.topic] = (t.type_name, t.hash)
        rows.append((t.direction, t.topic, t.type_name, t.hash[:12], verdict, rate, size, sample))
    print(f"{'dir':3} {'topic':34} {'type':28} {'hash':12} {'verdict':13} {'Hz':>6} {'bytes':>5}  sample")
    for d, topic, type_, h, verdict, rate, size, sample in rows:
        print(f"{d:3} {topic:34} {type_:28} {h:12} {verdict:13} {rate:6.1f} {size:>5}  {sample}")
    return ins


def offboard_check(session, listener: Listener, ins: dict[str, tuple[str, str]], system_id: int,
                   attachment: bool, timestamp_mode: str) -> bool:
    """Stream offboard_control_mode + vehicle_attitude_setpoint at 50 Hz, switch to OFFBOARD and
    arm with vehicle_command, report PX4's vehicle_command_ack and vehicle_status, disarm."""
    registry = listener.registry
    pubs, codecs = {}, {}
    for topic in ("offboard_control_mode", "vehicle_attitude_setpoint", "vehicle_command"):
        if topic not in ins:
            print(f"offboard check: PX4 does not subscribe {topic}")
            return False
        type_name, h = ins[topic]
        codecs[topic] = registry.codec(type_name, h)
        pubs[topic] = session.declare_publisher(uorb.in_key(topic, type_name, h))
    listener.watched |= {"vehicle_command_ack", "vehicle_status"}
    seq = collections.Counter()
    gid = bytes(range(16))

    def stamp() -> int:
        """0, or PX4's clock now (its last timestamp seen plus the time since, in microseconds)."""
        if timestamp_mode == "zero" or listener.clock is None:
            return 0
        mono, ts = listener.clock
        return ts + int((time.monotonic() - mono) * 1e6)

    def put(topic: str, msg: dict) -> None:
        seq[topic] += 1
        kw = {"attachment": uorb.build_attachment(seq[topic], msg["timestamp"], gid)} if attachment else {}
        pubs[topic].put(codecs[topic].encode(msg), **kw)

    def command(cmd: int, p1: float = 0.0, p2: float = 0.0) -> None:
        put("vehicle_command", {"timestamp": stamp(), "command": cmd, "param1": p1, "param2": p2,
                                "param5": math.nan, "param6": math.nan, "param7": math.nan,
                                "target_system": system_id, "target_component": 1, "source_system": 255,
                                "source_component": 190, "confirmation": 0, "from_external": True})

    stop = threading.Event()

    def stream() -> None:
        period = 1 / 50
        nxt = time.monotonic()
        while not stop.is_set():
            ts = stamp()
            put("offboard_control_mode", {"timestamp": ts, "attitude": True})
            put("vehicle_attitude_setpoint", {"timestamp": ts, "q_d": [1.0, 0.0, 0.0, 0.0],
                                              "thrust_body": [0.0, 0.0, -0.05]})
            nxt += period
            time.sleep(max(0.0, nxt - time.monotonic()))

    th = threading.Thread(target=stream, daemon=True)
    th.start()
    ok = False
    try:
        time.sleep(1.5)
        steps = (("DO_SET_MODE offboard", VEHICLE_CMD_DO_SET_MODE, 1.0, modes.MAIN_OFFBOARD),
                 ("ARM", VEHICLE_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0))
        for label, cmd, p1, p2 in steps:
            n_ack = len(listener.watch["vehicle_command_ack"])
            command(cmd, p1, p2)
            end = time.monotonic() + 3.0
            ack = None
            while time.monotonic() < end and ack is None:
                time.sleep(0.05)
                with listener.lock:
                    ack = next((a for a in listener.watch["vehicle_command_ack"][n_ack:] if a["command"] == cmd), None)
            print(f"{label}: ack {summary(ack, 8) if ack else 'NONE within 3 s'}")
        time.sleep(1.0)
        with listener.lock:
            st = listener.watch["vehicle_status"][-1] if listener.watch["vehicle_status"] else None
        if st:
            ok = st["nav_state"] == modes.NAV_OFFBOARD and st["arming_state"] == ARMING_STATE_ARMED
            print(f"vehicle_status: nav_state={st['nav_state']} arming_state={st['arming_state']} "
                  f"nav_state_user_intention={st['nav_state_user_intention']} failsafe={st['failsafe']} "
                  f"latest_arming_reason={st['latest_arming_reason']} "
                  f"pre_flight_checks_pass={st['pre_flight_checks_pass']}")
        command(VEHICLE_CMD_COMPONENT_ARM_DISARM, 0.0, 0.0)
        time.sleep(0.5)
    finally:
        stop.set()
        th.join(timeout=2)
    print(f"offboard check ({'with' if attachment else 'without'} attachment, timestamps {timestamp_mode}): "
          f"{'ACCEPTED (OFFBOARD and armed)' if ok else 'NOT accepted'}")
    return ok


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--px4-sitl", required=True, help="PX4 SITL build folder, or a launcher beside one")
    ap.add_argument("-i", "--instance", type=int, default=6)
    ap.add_argument("--port", type=int, default=7466, help="the router's TCP port on 127.0.0.1")
    ap.add_argument("--window", type=float, default=4.0, help="seconds over which rates are measured")
    ap.add_argument("--ready-timeout", type=float, default=20.0, help="seconds to wait for pre-flight checks")
    ap.add_argument("--no-offboard", action="store_true", help="skip the OFFBOARD/arm check")
    ap.add_argument("--attachment", action="store_true", help="send an rmw_zenoh attachment with our samples")
    ap.add_argument("--timestamps", choices=("zero", "px4"), default="zero",
                    help="timestamp of our samples: 0, or PX4's clock as seen in vehicle_status")
    args = ap.parse_args(argv)

    registry = Registry.default()
    session = open_router(args.port)
    proc = None
    ok = True
    try:
        listener = Listener(session, registry)
        listener.watched.add("vehicle_status")
        proc = start_px4(args.px4_sitl, args.instance, args.port)
        print(f"PX4 instance {args.instance} (pid {proc.pid}, system id {proc.system_id}) "
              f"booted in {proc.boot_s:.1f} s")
        end = time.monotonic() + 10
        while not listener.count and time.monotonic() < end:
            time.sleep(0.1)
        time.sleep(1.0)
        listener.reset_counts()
        time.sleep(args.window)
        ins = discovery_table(listener, args.window)
        if not args.no_offboard:
            end = time.monotonic() + args.ready_timeout
            while time.monotonic() < end:
                st = listener.watch.get("vehicle_status")
                if st and st[-1]["pre_flight_checks_pass"]:
                    break
                time.sleep(0.2)
            ok = offboard_check(session, listener, ins, proc.system_id, args.attachment, args.timestamps)
    finally:
        if proc is not None:
            proc.stop()
            print(f"PX4 instance {args.instance} stopped")
        session.close()
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
