"""px4_bridge: the only process that talks to the autopilot.

PX4 (SITL over UDP, a flight controller on serial or TCP, or PX4's own uORB topics through its
Zenoh module) to and from the Zenoh keys of one vehicle: IMU, barometer, GPS, PX4's local
position, attitude and ground truth, the vehicle status, status texts and command acks out (each
with PX4's sample time ``t_us`` and the host receive time ``rx_us``); setpoints in through the
safety gate (each sent at most once, never repeated) and vehicle commands through queryables
answered with PX4's final verdict.

This file is the entry point: the configuration, then the link's shell, ``mavlink/bridge.py``
(MAVLink, the default) or ``uorb/bridge.py`` (``--uorb LOCATOR``), on one Service.
"""

from __future__ import annotations

import sys

from services.px4_bridge.config import SERVICE, build_parser, config_from_args
from services.px4_bridge.mavlink.bridge import Bridge
from services.px4_bridge.uorb.bridge import UorbBridge
from services.runtime import ConfigError, Service

# --- entry point ----------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        conf = config_from_args(args)
    except ConfigError as exc:
        print(f"px4_bridge: {exc}", file=sys.stderr)
        return 2
    try:
        with Service(SERVICE, conf.runtime) as svc:
            try:
                bridge = UorbBridge(conf, svc) if conf.uorb_listen else Bridge(conf, svc)
            except OSError as exc:
                svc.log.error("cannot open the link to PX4 %s: %s", conf.uorb_listen or conf.mavlink, exc)
                return 1
            bridge.start()
            svc.run_forever()
            failed = svc.failed_thread is not None
    except OSError as exc:
        print(f"px4_bridge: {exc}", file=sys.stderr)
        return 1
    if failed:  # not a clean stop: let a supervisor (systemd, compose) see it and restart us
        print(f"px4_bridge: stopped because {svc.exit_reason}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
