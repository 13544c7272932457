"""A tiny service on the shared runtime, for the runtime's own tests.

It republishes every ImuSample it receives on ``uav/<v>/test/echo`` (same schema), so a test
can see typed messages cross two processes and rejections being counted.
"""

from __future__ import annotations

import argparse
import sys

from schemas import keys
from services.runtime import Service, add_runtime_args, build_config

ECHO = keys.Topic("echo", "test/echo", keys.IMU.schema, "echo_service", "tests", "as received")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="echo_service")
    parser.add_argument("--name", default="echo")
    parser.add_argument("--direct", action="store_true", help="echo on Zenoh's receive thread (a direct callback)")
    add_runtime_args(parser)
    args = parser.parse_args(argv)
    conf = build_config(args.name, args)
    with Service(args.name, conf) as svc:
        out = svc.publisher(ECHO)

        def on_imu(msg):
            svc.counters["echoed"] = svc.counters.get("echoed", 0) + 1
            out.put(msg)

        svc.subscribe(keys.IMU, on_imu, direct=args.direct)
        svc.run_forever()
    return 0


if __name__ == "__main__":
    sys.exit(main())
