"""What the bridge reports: the vehicle status (on ``px4/status``) and its health counters.

Pure: built from the receive path's state (inbound.py), the gate's counts (outbound.py), the
shell's own counts and the transport's, at the times handed in.
"""

from __future__ import annotations

from schemas.messages import LinkStats, VehicleStatus
from services.px4_bridge.mavlink.inbound import Inbound
from services.px4_bridge.outbound import GateSnapshot


def vehicle_status(rx: Inbound, gate: GateSnapshot, now_s: float, px4_now_us: int) -> VehicleStatus:
    """The vehicle's state as PX4 last said it, the link's statistics and the setpoints' fate."""
    ts = rx.clock.timesync
    link = LinkStats(
        rates_hz=dict(rx.rates.rates_hz), received=rx.seq.received, seq_gaps=rx.seq.gaps,
        parse_errors=rx.stats["parse_errors"], reconnects=rx.link.reconnects,
        last_heartbeat_age_s=round(rx.link.heartbeat_age(now_s), 3),
        timesync_offset_us=(ts.offset_ns or 0) // 1000, timesync_rtt_us=(ts.rtt_ns or 0) // 1000,
    )
    msg = rx.vehicle.to_status(link_up=rx.link.up, sysid=rx.pin.system or 0, link=link,
                               setpoints_forwarded=gate.forwarded, setpoint_rejections=gate.rejections)
    msg.setpoint_sources, msg.setpoint_holder = gate.sources, gate.holder
    msg.t_us = px4_now_us
    msg.rx_us = rx.last_heartbeat_rx_us
    return msg


def health_counters(shell_stats: dict[str, int], rx: Inbound, gate: GateSnapshot, imu_published: int,
                    transport, setpoint_send_errors: int) -> dict[str, float]:
    """The counters of the bridge's health message (``health/px4_bridge``)."""
    c: dict[str, float] = {}
    for k, v in [*shell_stats.items(), *rx.stats.items()]:  # copies: other threads write (never add) keys
        c[k] = v
    imu = rx.imu
    c.update(link_up=1.0 if rx.link.up else 0.0, reconnects=rx.link.reconnects, seq_gaps=rx.seq.gaps,
             imu_published=imu_published, **imu.timing.counters(), **rx.baro.counters(),
             setpoints_forwarded=gate.forwarded,
             setpoints_rejected=sum(gate.rejections.values()),
             setpoint_clock_resets=gate.clock_resets, setpoint_handovers=gate.handovers,
             setpoint_send_errors=setpoint_send_errors, foreign_datagrams=transport.foreign,
             tx_sent=transport.sent, tx_errors=transport.send_errors, timesync_steps=rx.clock.timesync.steps)
    rtt = rx.clock.timesync.rtt_ns
    if rtt is not None:
        c["timesync_rtt_us"] = rtt // 1000
    return c


def new_drops(before: dict[str, float], after: dict[str, float], transport) -> list[str]:
    """What the counters say was newly dropped for the link's sake, each said as a log line."""
    lines = []
    n = after.get("foreign_datagrams", 0) - before.get("foreign_datagrams", 0)
    if n > 0:
        lines.append(f"{n:.0f} datagrams from {transport.last_foreign_from} dropped: the autopilot is pinned to "
                     f"{transport.pinned} (spoofed or stray traffic)")
    n = after.get("signature_rejected", 0) - before.get("signature_rejected", 0)
    if n > 0:
        lines.append(f"{n:.0f} MAVLink messages with a missing or wrong signature dropped (signing is on)")
    return lines
