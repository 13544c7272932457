"""The sequencer's reading of PX4's VehicleStatus: the mode by name or number, offboard or
landing, a refusal said as a sentence from the ack and PX4's status texts, and an accepted
command the status does not show."""

from __future__ import annotations

from schemas.messages import VehicleCommandResult, VehicleStatus
from services.px4.modes import LANDING_NAV_STATES, NAV_OFFBOARD, NAV_STATE_NAMES

# LANDING_NAV_STATES: the modes in which PX4 lands by itself (RTL's landing phase is not visible
# in nav_state)
_NAV_BY_NAME = {name: nav for nav, name in NAV_STATE_NAMES.items()}


def nav_state_of(s: VehicleStatus) -> int:
    """PX4's nav_state, from the name the bridge decoded when it has one, else the number."""
    return _NAV_BY_NAME.get(s.nav_state_name, s.nav_state)


def is_offboard(s: VehicleStatus | None) -> bool:
    return s is not None and nav_state_of(s) == NAV_OFFBOARD


def is_landing(s: VehicleStatus | None) -> bool:
    """PX4 is landing by itself (AUTO_LAND, DESCEND, PRECLAND)."""
    return s is not None and nav_state_of(s) in LANDING_NAV_STATES


def mode_name(s: VehicleStatus | None) -> str:
    if s is None:
        return "UNKNOWN"
    if s.nav_state_name and s.nav_state_name != "UNKNOWN":
        return s.nav_state_name
    return NAV_STATE_NAMES.get(s.nav_state, f"nav_state {s.nav_state}")


_WHAT = {"set_mode": "switching to OFFBOARD", "arm": "arming", "disarm": "disarming", "land": "landing"}
_TEXT_HINTS = ("denied", "fail", "reject", "not ", "unavailable", "unable", "cannot", "can't", "refus", "error")


def describe_refusal(command: str, result: VehicleCommandResult | None, error: str, texts: list[str]) -> str:
    """A sentence a person understands, from the ack result and PX4's status texts."""
    what = _WHAT.get(command, command)
    if result is None:
        return f"no answer from the bridge for {what}: {error or 'query failed'}"
    seen: list[str] = []
    for t in [*result.status_texts, *texts]:
        t = t.strip()
        if t and t not in seen:
            seen.append(t)
    relevant = [t for t in seen if any(h in t.lower() for h in _TEXT_HINTS)] or seen
    if relevant:
        return f"PX4 refused {what}: {'; '.join(relevant[-3:])}"
    if result.result < 0:
        msg = result.message or "timeout"
        return f"no acknowledgement from PX4 for {what}: {msg}"
    return (f"PX4 refused {what}: {result.result_name}, with no reason text (PX4 sends texts only to links whose "
            "heartbeat is typed GCS, and reports most arming-check failures as MAVLink events, which the bridge "
            "does not decode)")


# per command: what PX4 accepted, and what the status shows instead (None: the mode)
_UNCONFIRMED = {"set_mode": ("OFFBOARD", None), "arm": ("arming", "disarmed"), "disarm": ("disarming", "armed"),
                "land": ("LAND", None)}


def describe_unconfirmed(command: str, status: VehicleStatus | None, confirm_timeout_s: float) -> str:
    """An accepted command that the status still does not show after the confirm window."""
    what, shows = _UNCONFIRMED.get(command, (command, None))
    return (f"PX4 accepted {what} but the status still shows {shows or mode_name(status)} after "
            f"{confirm_timeout_s:g} s")
