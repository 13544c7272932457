"""A small declarative mission: take off, hold, altitude steps, moves, land (pure; parsing only).

Altitudes are metres above the take-off point (up positive), positions metres north and east of
it; the controller converts them to its NED frame. A file (TOML or YAML) looks like::

    name = "hover-and-step"
    position_hold = true          # optional: hold x, y (the take-off point unless a goto moves it)
    [[steps]]
    takeoff = 2.0                 # climb to 2 m and settle
    [[steps]]
    hold = 5.0                    # hold for 5 s
    [[steps]]
    altitude = 5.0                # step to 5 m and settle
    [[steps]]
    hold = 10.0
    [[steps]]
    goto = { north_m = 3.0, east_m = 2.0, up_m = 5.0 }   # move (any of the three; the rest kept)
    [[steps]]
    land = true

A ``goto`` needs ``position_hold``. Each step is either the short form above (one key) or the
long form with its options::

    { type = "altitude", altitude_m = 5.0, timeout_s = 20, tolerance_m = 0.1 }

A mission always ends with a landing: one is appended when the last step is not ``land``.

A mission may also say the wind the simulator should blow (``wind = { speed_m_s = 5,
from_deg = 270, gust_rms_m_s = 1 }``): the controller never uses it (it is not told the wind in
flight either); ``flightstack sitl`` hands it to the sim.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from services.runtime import settings

KINDS = ("takeoff", "altitude", "hold", "goto", "land")
MAX_ALTITUDE_M = 100.0
MAX_DISTANCE_M = 1000.0  # a goto's north / east from the take-off point


class MissionError(ValueError):
    """A mission that cannot be flown, with the step and field named."""


@dataclass(frozen=True)
class Step:
    kind: str  # "takeoff", "altitude", "hold", "goto", "land"
    altitude_m: float | None = None  # takeoff / altitude / goto (up_m): target above the take-off point
    north_m: float | None = None  # goto: target north of the take-off point (None: kept)
    east_m: float | None = None  # goto: target east of the take-off point (None: kept)
    duration_s: float | None = None  # hold
    timeout_s: float | None = None  # takeoff / altitude: fail if not settled by then (None: auto)
    tolerance_m: float = 0.10  # takeoff / altitude / goto: settled when this close (each axis) ...
    settle_speed_m_s: float = 0.25  # ... and slower than this

    @property
    def name(self) -> str:
        if self.kind in ("takeoff", "altitude"):
            return f"{self.kind} {self.altitude_m:g} m"
        if self.kind == "hold":
            return f"hold {self.duration_s:g} s"
        if self.kind == "goto":
            parts = [f"{k} {v:g} m" for k, v in (("north", self.north_m), ("east", self.east_m),
                                                 ("up", self.altitude_m)) if v is not None]
            return "goto " + ", ".join(parts)
        return "land"

    def auto_timeout_s(self, from_altitude_m: float, distance_m: float = 0.0) -> float:
        """15 s plus 2 s per metre of the climb or of the horizontal move, whichever is longer."""
        if self.timeout_s is not None:
            return self.timeout_s
        climb = abs(self.altitude_m - from_altitude_m) if self.altitude_m is not None else 0.0
        return 15.0 + max(climb, distance_m) / 0.5


@dataclass(frozen=True)
class Wind:
    """The wind a simulator should blow (the sim's first-order Gauss-Markov gusts per axis)."""

    speed_m_s: float = 0.0
    from_deg: float = 0.0  # where it blows from, clockwise from north (meteorological)
    gust_rms_m_s: float = 0.0
    gust_tau_s: float = 2.0

    def ned_m_s(self) -> tuple[float, float, float]:
        """The mean wind's velocity (where the air goes), NED m/s."""
        to = math.radians(self.from_deg) + math.pi
        return (self.speed_m_s * math.cos(to), self.speed_m_s * math.sin(to), 0.0)


@dataclass(frozen=True)
class Mission:
    steps: tuple[Step, ...]
    name: str = "mission"
    position_hold: bool = False
    wind: Wind | None = None  # for a simulator; never used by the controller

    def describe(self) -> str:
        return " -> ".join(s.name for s in self.steps)


def _num(value: Any, where: str, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise MissionError(f"{where}: expected a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or not lo <= v <= hi:
        raise MissionError(f"{where}: {v:g} is outside [{lo:g}, {hi:g}]")
    return v


def parse_step(raw: Any, index: int, max_altitude_m: float = MAX_ALTITUDE_M) -> Step:
    where = f"step {index + 1}"
    if not isinstance(raw, dict) or not raw:
        raise MissionError(f"{where}: expected a table like {{takeoff = 2.0}}, got {raw!r}")
    raw = dict(raw)
    if "type" in raw:
        kind = raw.pop("type")
        if kind not in KINDS:
            raise MissionError(f"{where}: type {kind!r} is not one of {', '.join(KINDS)}")
        if kind in ("takeoff", "altitude"):
            value = raw.pop("altitude_m", None)
        else:
            value = raw.pop("duration_s", None) if kind == "hold" else None
    else:
        present = [k for k in KINDS if k in raw]
        if len(present) != 1:
            raise MissionError(f"{where}: needs exactly one of {', '.join(KINDS)} (or 'type'), got {sorted(raw)}")
        kind = present[0]
        value = raw.pop(kind)
    opts: dict[str, Any] = {}
    if kind in ("takeoff", "altitude"):
        if value is None:
            raise MissionError(f"{where} ({kind}): needs an altitude in m (altitude_m)")
        opts["altitude_m"] = _num(value, f"{where} ({kind}) altitude", 0.3, max_altitude_m)
        for key, lo, hi in (("timeout_s", 1.0, 3600.0), ("tolerance_m", 0.02, 5.0), ("settle_speed_m_s", 0.02, 5.0)):
            if key in raw:
                opts[key] = _num(raw.pop(key), f"{where} ({kind}) {key}", lo, hi)
    elif kind == "goto":
        # short form goto = {...}; long form {type = "goto", north_m = ..., ...}
        target = {k: raw.pop(k) for k in ("north_m", "east_m", "up_m") if k in raw} if value is None else value
        if not isinstance(target, dict) or not target:
            raise MissionError(f"{where} (goto): write goto = {{north_m = 3, east_m = 2, up_m = 5}} (any of the "
                               f"three), got {target!r}")
        target = dict(target)
        for key, name, lo, hi in (("north_m", "north_m", -MAX_DISTANCE_M, MAX_DISTANCE_M),
                                  ("east_m", "east_m", -MAX_DISTANCE_M, MAX_DISTANCE_M),
                                  ("up_m", "altitude_m", 0.3, max_altitude_m)):
            if key in target:
                opts[name] = _num(target.pop(key), f"{where} (goto) {key}", lo, hi)
        if target:
            raise MissionError(f"{where} (goto): unknown field(s) {', '.join(sorted(target))}; "
                               "a goto has north_m, east_m, up_m")
        if not opts:
            raise MissionError(f"{where} (goto): needs at least one of north_m, east_m, up_m")
        for key, lo, hi in (("timeout_s", 1.0, 3600.0), ("tolerance_m", 0.02, 5.0), ("settle_speed_m_s", 0.02, 5.0)):
            if key in raw:
                opts[key] = _num(raw.pop(key), f"{where} (goto) {key}", lo, hi)
    elif kind == "hold":
        if value is None:
            raise MissionError(f"{where} (hold): needs a duration in s (duration_s)")
        opts["duration_s"] = _num(value, f"{where} (hold) duration", 0.0, 24 * 3600.0)
    else:  # land
        if value not in (None, True):
            raise MissionError(f"{where} (land): write land = true, got {value!r}")
    if raw:
        raise MissionError(f"{where} ({kind}): unknown field(s) {', '.join(sorted(raw))}")
    return Step(kind=kind, **opts)


def parse_wind_flag(text: str) -> Wind:
    """``--wind SPEED[@FROM_DEG][,gust=RMS][,tau=S]``: ``5@270,gust=1`` is 5 m/s from the west with
    1 m/s RMS gusts."""
    head, *opts = [part.strip() for part in text.split(",")]
    speed, _, from_deg = head.partition("@")
    raw: dict[str, Any] = {}
    try:
        raw["speed_m_s"] = float(speed)
        if from_deg:
            raw["from_deg"] = float(from_deg)
        for opt in opts:
            key, sep, value = opt.partition("=")
            names = {"gust": "gust_rms_m_s", "tau": "gust_tau_s"}
            if not sep or key not in names:
                raise MissionError(f"--wind {text!r}: {opt!r} is not gust=RMS or tau=S")
            raw[names[key]] = float(value)
    except ValueError:
        raise MissionError(f"--wind {text!r}: expected SPEED[@FROM_DEG][,gust=RMS][,tau=S], "
                           "e.g. 5@270,gust=1") from None
    return parse_wind(raw)


def parse_wind(raw: Any) -> Wind:
    """``wind = { speed_m_s = 5, from_deg = 270, gust_rms_m_s = 1, gust_tau_s = 2 }``."""
    if not isinstance(raw, dict):
        raise MissionError(f"wind: expected a table like {{speed_m_s = 5, from_deg = 270}}, got {raw!r}")
    raw = dict(raw)
    opts = {}
    for key, lo, hi in (("speed_m_s", 0.0, 30.0), ("from_deg", -360.0, 360.0), ("gust_rms_m_s", 0.0, 10.0),
                        ("gust_tau_s", 0.05, 600.0)):
        if key in raw:
            opts[key] = _num(raw.pop(key), f"wind {key}", lo, hi)
    if raw:
        raise MissionError(f"wind: unknown field(s) {', '.join(sorted(raw))}; a wind has speed_m_s, from_deg, "
                           "gust_rms_m_s, gust_tau_s")
    return Wind(**opts)


def validate_steps(steps: list[Step]) -> tuple[Step, ...]:
    if not steps:
        raise MissionError("the mission has no steps")
    if steps[0].kind != "takeoff":
        raise MissionError(f"step 1 must be a takeoff, got {steps[0].kind}")
    for i, s in enumerate(steps[1:], start=2):
        if s.kind == "takeoff":
            raise MissionError(f"step {i}: only the first step can be a takeoff")
    for i, s in enumerate(steps[:-1], start=1):
        if s.kind == "land":
            raise MissionError(f"step {i}: land must be the last step")
    if steps[-1].kind != "land":
        steps = [*steps, Step(kind="land")]
    return tuple(steps)


def mission_from_dict(doc: Any, max_altitude_m: float = MAX_ALTITUDE_M) -> Mission:
    if not isinstance(doc, dict):
        raise MissionError(f"a mission is a table with 'steps', got {type(doc).__name__}")
    doc = dict(doc)
    raw_steps = doc.pop("steps", None)
    if not isinstance(raw_steps, list):
        raise MissionError("a mission needs 'steps', a list of steps")
    name = doc.pop("name", "mission")
    if not isinstance(name, str):
        raise MissionError(f"name must be a string, got {name!r}")
    position_hold = doc.pop("position_hold", False)
    if not isinstance(position_hold, bool):
        raise MissionError(f"position_hold must be true or false, got {position_hold!r}")
    wind = parse_wind(doc.pop("wind")) if "wind" in doc else None
    if doc:
        raise MissionError(f"unknown mission field(s): {', '.join(sorted(doc))}")
    steps = [parse_step(s, i, max_altitude_m) for i, s in enumerate(raw_steps)]
    if not position_hold:
        for i, st in enumerate(steps, start=1):
            if st.kind == "goto" and (st.north_m is not None or st.east_m is not None):
                raise MissionError(f"step {i} ({st.name}): a horizontal goto needs position_hold = true")
    return Mission(steps=validate_steps(steps), name=name, position_hold=position_hold, wind=wind)


# the missions the project ships: ``--mission steps`` names services/controller/missions/steps.yaml
SHIPPED_MISSIONS_DIR = Path(__file__).resolve().parent / "missions"
MISSION_SUFFIXES = (".toml", ".yaml", ".yml", ".json")


def shipped_missions() -> dict[str, Path]:
    return {p.stem: p for p in sorted(SHIPPED_MISSIONS_DIR.iterdir()) if p.suffix in MISSION_SUFFIXES}


def resolve_mission(path: str | Path) -> Path:
    """A mission file: a path, or the name of a shipped mission. Raises MissionError listing the
    shipped ones when it is neither (never another mission than the one asked for)."""
    p = Path(path)
    if p.is_file():
        return p
    shipped = shipped_missions()
    if p.suffix == "" and p.parent == Path(".") and p.name in shipped:
        return shipped[p.name]
    raise MissionError(f"mission {str(path)!r}: no such file, nor a shipped mission; the shipped missions are "
                       f"{', '.join(shipped)} ({SHIPPED_MISSIONS_DIR}), or give a .toml, .yaml or .json file")


def load_mission(path: str | Path, max_altitude_m: float = MAX_ALTITUDE_M) -> Mission:
    """A mission from a .toml, .yaml/.yml or .json file, or a shipped mission's name. Raises
    MissionError naming the problem."""
    p = resolve_mission(path)
    doc = settings.read_table(p, "mission file", error=MissionError)
    try:
        return mission_from_dict(doc, max_altitude_m)
    except MissionError as exc:
        raise MissionError(f"mission file {p}: {exc}") from None


def simple_mission(
    takeoff_m: float = 2.0,
    hold_s: float = 5.0,
    steps_m: list[float] | tuple[float, ...] = (),
    step_hold_s: float = 5.0,
    position_hold: bool = False,
    max_altitude_m: float = MAX_ALTITUDE_M,
) -> Mission:
    """The CLI flags' mission: take off, hold, then each altitude step with a hold, land."""
    raw: list[dict[str, Any]] = [{"takeoff": takeoff_m}]
    if hold_s > 0:
        raw.append({"hold": hold_s})
    for alt in steps_m:
        raw.append({"altitude": alt})
        if step_hold_s > 0:
            raw.append({"hold": step_hold_s})
    raw.append({"land": True})
    return mission_from_dict({"name": "cli", "steps": raw, "position_hold": position_hold}, max_altitude_m)


@dataclass
class MissionResult:
    """What running a mission produced (the Python API's return value)."""

    success: bool
    phase: str
    reason: str
    steps_completed: int = 0
    steps_total: int = 0
    timeline: list[tuple[float, str, str]] = field(default_factory=list)  # (t since start, phase, reason)
    first_setpoint_to_armed_s: float | None = None
    flight_time_s: float | None = None
    touchdown_vz_m_s: float | None = None  # estimated descent speed just before touchdown (m/s, down positive)
