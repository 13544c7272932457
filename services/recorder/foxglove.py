"""A Foxglove layout for a flight's recording.mcap: the plots a pilot looks at, on named fields.

The recorder writes one channel per Zenoh key (topic ``uav/<vehicle>/...``) with the JSON Schema of
its message, so Foxglove's message paths are ``<key>.<field>`` (``position_ned_m[2]`` for an
array element; keys need no quoting: they are ``[A-Za-z0-9_/-]``). Every path here is built from
the key table and checked against the channel schemas by tests/unit/recorder/test_foxglove.py, so a renamed
field fails a test instead of leaving an empty plot. ``flightstack layout`` writes it for any
vehicle; docs/foxglove/flight-layout.json is vehicle 1's (import it in Foxglove: Layouts ->
Import from file).

NED is down-positive: altitudes and vertical speeds are shown up-positive with Foxglove's
``.@negative`` modifier, angles in degrees with ``.@rad2deg``.
"""

from __future__ import annotations

from dataclasses import dataclass

from schemas import keys
from schemas.messages import LOOP_HOPS


@dataclass(frozen=True)
class Series:
    """One line of a plot (or one row of a state panel): a field of a key's message."""

    topic: keys.Topic
    field: str  # message path below the message: "z_ned_m", "position_ned_m[2]", "window.total.p50_us"
    label: str
    modifier: str = ""  # Foxglove math modifier: "@negative", "@rad2deg"

    def path(self, vehicle: str) -> str:
        return f"{self.topic.key(vehicle)}.{self.field}" + (f".{self.modifier}" if self.modifier else "")


@dataclass(frozen=True)
class Panel:
    kind: str  # "Plot" or "StateTransitions" (Foxglove panel types)
    title: str
    series: tuple[Series, ...]


def _up(topic: keys.Topic, field: str, label: str) -> Series:
    return Series(topic, field, label, "@negative")


def _deg(topic: keys.Topic, field: str, label: str) -> Series:
    return Series(topic, field, label, "@rad2deg")


PANELS: tuple[Panel, ...] = (
    Panel("Plot", "Altitude, m (up; truth, estimate, setpoint)", (
        _up(keys.GROUND_TRUTH, "position_ned_m[2]", "truth (sim)"),
        _up(keys.PX4_GROUND_TRUTH, "position_ned_m[2]", "truth (PX4 SIH)"),
        _up(keys.ESTIMATOR_STATE, "z_ned_m", "estimate"),
        _up(keys.CONTROLLER_STATUS, "z_setpoint_ned_m", "setpoint"),
    )),
    Panel("Plot", "Vertical speed, m/s (up)", (
        _up(keys.GROUND_TRUTH, "velocity_ned_m_s[2]", "truth (sim)"),
        _up(keys.PX4_GROUND_TRUTH, "velocity_ned_m_s[2]", "truth (PX4 SIH)"),
        _up(keys.ESTIMATOR_STATE, "vz_ned_m_s", "estimate"),
        _up(keys.CONTROLLER_STATUS, "vz_setpoint_ned_m_s", "setpoint"),
    )),
    Panel("Plot", "Thrust, 0..1 (commanded, learnt hover)", (
        Series(keys.ATTITUDE_SETPOINT, "thrust", "setpoint sent"),
        Series(keys.CONTROLLER_STATUS, "hover_thrust", "hover thrust (learnt)"),
    )),
    Panel("Plot", "Roll and pitch, deg (truth, estimate)", (
        _deg(keys.GROUND_TRUTH, "roll_rad", "roll truth (sim)"),
        _deg(keys.PX4_GROUND_TRUTH, "roll_rad", "roll truth (PX4 SIH)"),
        _deg(keys.ESTIMATOR_STATE, "roll_rad", "roll estimate"),
        _deg(keys.GROUND_TRUTH, "pitch_rad", "pitch truth (sim)"),
        _deg(keys.PX4_GROUND_TRUTH, "pitch_rad", "pitch truth (PX4 SIH)"),
        _deg(keys.ESTIMATOR_STATE, "pitch_rad", "pitch estimate"),
    )),
    Panel("StateTransitions", "PX4 mode, armed, controller phase", (
        Series(keys.VEHICLE_STATUS, "nav_state_name", "PX4 mode"),
        Series(keys.VEHICLE_STATUS, "armed", "armed"),
        Series(keys.VEHICLE_STATUS, "landed_state_name", "landed state"),
        Series(keys.CONTROLLER_STATUS, "phase", "controller phase"),
    )),
    Panel("Plot", "Loop latency, us (IMU datagram in -> setpoint out, 1 s windows)", (
        Series(keys.LOOP_LATENCY, "window.total.p50_us", "total p50"),
        Series(keys.LOOP_LATENCY, "window.total.p99_us", "total p99"),
        Series(keys.LOOP_LATENCY, "window.total.max_us", "total max"),
        *(Series(keys.LOOP_LATENCY, f"window.{hop}.p50_us", f"{hop} p50") for hop in LOOP_HOPS if hop != "total"),
    )),
)


def _panel_config(panel: Panel, vehicle: str) -> dict:
    if panel.kind == "Plot":
        return {"title": panel.title, "paths": [
            {"value": s.path(vehicle), "label": s.label, "enabled": True, "timestampMethod": "receiveTime"}
            for s in panel.series],
            "showXAxisLabels": True, "showYAxisLabels": True, "showLegend": True, "legendDisplay": "floating",
            "isSynced": True, "xAxisVal": "timestamp"}
    return {"title": panel.title, "paths": [
        {"value": s.path(vehicle), "label": s.label, "timestampMethod": "receiveTime"} for s in panel.series],
        "isSynced": True}


def _stack(ids: list[str]) -> str | dict:
    """Panels stacked top to bottom, each the same height."""
    if len(ids) == 1:
        return ids[0]
    return {"first": ids[0], "second": _stack(ids[1:]), "direction": "column", "splitPercentage": 100.0 / len(ids)}


def layout(vehicle: str = "1") -> dict:
    """The layout document (Foxglove's "Import from file" format) for one vehicle's keys."""
    keys.vehicle_prefix(vehicle)  # raises ValueError on an id that is not a key segment
    ids = [f"{p.kind}!flightstack{i}" for i, p in enumerate(PANELS)]
    return {
        "configById": {pid: _panel_config(p, vehicle) for pid, p in zip(ids, PANELS, strict=True)},
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": {"first": _stack(ids[:3]), "second": _stack(ids[3:]), "direction": "row", "splitPercentage": 50.0},
    }


def series() -> list[Series]:
    return [s for p in PANELS for s in p.series]
