"""Asking PX4 for what the bridge needs once the link is up: the stream rates
(MAV_CMD_SET_MESSAGE_INTERVAL per message, at link up and at every reconnect) and, when PX4 SIH
sends ground truth, SIH's ground origin (so HIL_STATE_QUATERNION becomes a local position).

No I/O here: each request is one command transaction run through the ``run`` port (the shell's
command scheduler, so it never overlaps a controller's command).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from services.px4_bridge import commands

SIH_ORIGIN_PARAMS = ("SIH_LOC_LAT0", "SIH_LOC_LON0", "SIH_LOC_H0")


@dataclass
class StreamReport:
    accepted: int = 0
    failed: list[tuple[str, str]] = field(default_factory=list)  # (message name, why)


def request_streams(streams: tuple[tuple[int, str, float], ...],
                    run: Callable[[commands.CommandSpec], commands.Outcome],
                    go_on: Callable[[], bool]) -> StreamReport:
    """Ask for every stream of ``(message id, name, Hz)`` (Hz <= 0: left alone) while ``go_on()``."""
    report = StreamReport()
    for msg_id, name, hz in streams:
        if not go_on():
            break
        if hz <= 0:
            continue
        out = run(commands.stream_interval_spec(msg_id, name, hz))
        if out.ok:
            report.accepted += 1
        else:
            report.failed.append((name, out.message))
    return report


def fetch_truth_origin(truth, run: Callable[[commands.CommandSpec], commands.Outcome], attempts: int,
                       param_types: dict[str, int]) -> None:
    """Ground truth is flowing (PX4 SIH): read SIH's ground origin once into ``truth``; if PX4
    cannot tell, the first sample's position is the origin (the vehicle on the ground at boot)."""
    values = []
    for name in SIH_ORIGIN_PARAMS:
        plan = commands.plan_request("get_param", param_name=name, timeout_s=2.0, attempts=attempts,
                                     param_types=param_types)
        out = run(plan.spec) if plan.spec is not None else None
        if out is None or not out.ok or out.param_value is None or not math.isfinite(out.param_value):
            break
        values.append(out.param_value)
    if len(values) == len(SIH_ORIGIN_PARAMS):
        truth.set_origin(*values, source="SIH_LOC_LAT0/LON0/H0")
    else:
        truth.fallback_origin()
