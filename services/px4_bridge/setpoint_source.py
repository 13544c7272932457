"""A constant attitude-setpoint stream on Zenoh, for exercising the bridge (tests, bench, a
bench-top check of a flight controller with props off). Not a controller: it publishes a fixed
attitude and thrust, freshly stamped, at a fixed rate, until stopped.

    python -m services.px4_bridge.setpoint_source --rate-hz 50 --thrust 0.3 --duration-s 5
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from schemas import keys
from schemas.messages import AttitudeSetpoint
from services.runtime import ConfigError, Service, add_runtime_args, build_config, now_us


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.px4_bridge.setpoint_source",
                                description="Publish a constant, freshly stamped attitude setpoint stream.")
    p.add_argument("--rate-hz", type=float, default=50.0)
    p.add_argument("--thrust", type=float, default=0.0, help="collective thrust 0..1 (default 0: props idle)")
    p.add_argument("--duration-s", type=float, default=math.inf, help="stop after this long (default: never)")
    p.add_argument("--name", default="setpoint_source", help="service name on Zenoh")
    add_runtime_args(p)
    args = p.parse_args(argv)
    if not (0 < args.rate_hz <= 1000) or not (0.0 <= args.thrust <= 1.0):
        print("setpoint_source: --rate-hz must be in (0, 1000] and --thrust in [0, 1]", file=sys.stderr)
        return 2
    try:
        conf = build_config(args.name, args)
    except ConfigError as exc:
        print(f"setpoint_source: {exc}", file=sys.stderr)
        return 2
    with Service(args.name, conf) as svc:
        pub = svc.publisher(keys.ATTITUDE_SETPOINT)
        source = svc.source_name
        period = 1.0 / args.rate_hz
        t_end = time.monotonic() + args.duration_s
        nxt = time.monotonic()
        sent = 0
        while not svc.stopping and time.monotonic() < t_end:
            pub.put(AttitudeSetpoint(t_us=now_us(), q_wxyz=(1.0, 0.0, 0.0, 0.0), thrust=args.thrust, source=source))
            sent += 1
            svc.counters["sent"] = sent
            nxt += period
            delay = nxt - time.monotonic()
            if delay < -0.5:
                nxt = time.monotonic()
            elif delay > 0:
                svc.wait(delay)
    return 0


if __name__ == "__main__":
    sys.exit(main())
