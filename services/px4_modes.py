"""PX4 flight modes, shared by the bridge and the sim's emulated autopilot: nav_state numbers
and names, HEARTBEAT custom_mode packing, and the mode names a caller may ask for in ``set_mode``.
Pure tables and functions, no I/O.

Facts from PX4 (msg/versioned/VehicleStatus.msg, src/modules/commander/px4_custom_mode.h):
``custom_mode = main_mode << 16 | sub_mode << 24``; ``get_px4_custom_mode(nav_state)`` maps each
nav_state to one (main, sub) pair, so the inverse below is exact except that DESCEND (12) is
reported as AUTO/LAND and so reads back as AUTO_LAND.
"""

from __future__ import annotations

from dataclasses import dataclass

# --- nav_state ------------------------------------------------------------------------------

NAV_STATE_NAMES: dict[int, str] = {
    0: "MANUAL",
    1: "ALTCTL",
    2: "POSCTL",
    3: "AUTO_MISSION",
    4: "AUTO_LOITER",
    5: "AUTO_RTL",
    6: "POSITION_SLOW",
    8: "ALTITUDE_CRUISE",
    10: "ACRO",
    12: "DESCEND",
    13: "TERMINATION",
    14: "OFFBOARD",
    15: "STAB",
    17: "AUTO_TAKEOFF",
    18: "AUTO_LAND",
    19: "AUTO_FOLLOW_TARGET",
    20: "AUTO_PRECLAND",
    21: "ORBIT",
    22: "AUTO_VTOL_TAKEOFF",
    **{23 + i: f"EXTERNAL{i + 1}" for i in range(8)},
}
NAV_STATE_BY_NAME: dict[str, int] = {v: k for k, v in NAV_STATE_NAMES.items()}

# --- main / sub modes -----------------------------------------------------------------------

MAIN_MANUAL = 1
MAIN_ALTCTL = 2
MAIN_POSCTL = 3
MAIN_AUTO = 4
MAIN_ACRO = 5
MAIN_OFFBOARD = 6
MAIN_STABILIZED = 7
MAIN_RATTITUDE_LEGACY = 8
MAIN_SIMPLE = 9
MAIN_TERMINATION = 10
MAIN_ALTITUDE_CRUISE = 11

MAIN_MODE_NAMES: dict[int, str] = {
    MAIN_MANUAL: "MANUAL",
    MAIN_ALTCTL: "ALTCTL",
    MAIN_POSCTL: "POSCTL",
    MAIN_AUTO: "AUTO",
    MAIN_ACRO: "ACRO",
    MAIN_OFFBOARD: "OFFBOARD",
    MAIN_STABILIZED: "STABILIZED",
    MAIN_RATTITUDE_LEGACY: "RATTITUDE_LEGACY",
    MAIN_SIMPLE: "SIMPLE",
    MAIN_TERMINATION: "TERMINATION",
    MAIN_ALTITUDE_CRUISE: "ALTITUDE_CRUISE",
}

SUB_AUTO_READY = 1
SUB_AUTO_TAKEOFF = 2
SUB_AUTO_LOITER = 3
SUB_AUTO_MISSION = 4
SUB_AUTO_RTL = 5
SUB_AUTO_LAND = 6
SUB_AUTO_FOLLOW_TARGET = 8
SUB_AUTO_PRECLAND = 9
SUB_AUTO_VTOL_TAKEOFF = 10
SUB_AUTO_EXTERNAL1 = 11  # .. EXTERNAL8 = 18

SUB_POSCTL_POSCTL = 0
SUB_POSCTL_ORBIT = 1
SUB_POSCTL_SLOW = 2

AUTO_SUB_MODE_NAMES: dict[int, str] = {
    SUB_AUTO_READY: "READY",
    SUB_AUTO_TAKEOFF: "TAKEOFF",
    SUB_AUTO_LOITER: "LOITER",
    SUB_AUTO_MISSION: "MISSION",
    SUB_AUTO_RTL: "RTL",
    SUB_AUTO_LAND: "LAND",
    SUB_AUTO_FOLLOW_TARGET: "FOLLOW_TARGET",
    SUB_AUTO_PRECLAND: "PRECLAND",
    SUB_AUTO_VTOL_TAKEOFF: "VTOL_TAKEOFF",
    **{SUB_AUTO_EXTERNAL1 + i: f"EXTERNAL{i + 1}" for i in range(8)},
}
POSCTL_SUB_MODE_NAMES: dict[int, str] = {SUB_POSCTL_POSCTL: "POSCTL", SUB_POSCTL_ORBIT: "ORBIT",
                                         SUB_POSCTL_SLOW: "SLOW"}

# PX4's get_px4_custom_mode(nav_state): nav_state -> (main, sub).
NAV_STATE_TO_MODE: dict[int, tuple[int, int]] = {
    0: (MAIN_MANUAL, 0),
    1: (MAIN_ALTCTL, 0),
    2: (MAIN_POSCTL, SUB_POSCTL_POSCTL),
    3: (MAIN_AUTO, SUB_AUTO_MISSION),
    4: (MAIN_AUTO, SUB_AUTO_LOITER),
    5: (MAIN_AUTO, SUB_AUTO_RTL),
    6: (MAIN_POSCTL, SUB_POSCTL_SLOW),
    8: (MAIN_ALTITUDE_CRUISE, 0),
    10: (MAIN_ACRO, 0),
    12: (MAIN_AUTO, SUB_AUTO_LAND),  # DESCEND is reported as AUTO/LAND
    13: (MAIN_TERMINATION, 0),
    14: (MAIN_OFFBOARD, 0),
    15: (MAIN_STABILIZED, 0),
    17: (MAIN_AUTO, SUB_AUTO_TAKEOFF),
    18: (MAIN_AUTO, SUB_AUTO_LAND),
    19: (MAIN_AUTO, SUB_AUTO_FOLLOW_TARGET),
    20: (MAIN_AUTO, SUB_AUTO_PRECLAND),
    21: (MAIN_POSCTL, SUB_POSCTL_ORBIT),
    22: (MAIN_AUTO, SUB_AUTO_VTOL_TAKEOFF),
    **{23 + i: (MAIN_AUTO, SUB_AUTO_EXTERNAL1 + i) for i in range(8)},
}
# The inverse; where two nav_states share a pair (DESCEND, AUTO_LAND) the real one wins.
MODE_TO_NAV_STATE: dict[tuple[int, int], int] = {
    pair: nav for nav, pair in NAV_STATE_TO_MODE.items() if nav != 12
}

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128


def pack_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """HEARTBEAT.custom_mode of a (main, sub) pair."""
    if not (0 <= main_mode <= 255 and 0 <= sub_mode <= 255):
        raise ValueError(f"main/sub mode out of range: {main_mode}/{sub_mode}")
    return (main_mode << 16) | (sub_mode << 24)


def unpack_custom_mode(custom_mode: int) -> tuple[int, int]:
    """(main, sub) from HEARTBEAT.custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def mode_label(main_mode: int, sub_mode: int) -> str:
    """A readable label of a (main, sub) pair even when no nav_state matches."""
    main = MAIN_MODE_NAMES.get(main_mode, f"MAIN{main_mode}")
    if main_mode == MAIN_AUTO:
        return f"AUTO_{AUTO_SUB_MODE_NAMES.get(sub_mode, f'SUB{sub_mode}')}"
    if main_mode == MAIN_POSCTL and sub_mode:
        return f"POSCTL_{POSCTL_SUB_MODE_NAMES.get(sub_mode, f'SUB{sub_mode}')}"
    return main if not sub_mode else f"{main}_SUB{sub_mode}"


def nav_state_from_mode(main_mode: int, sub_mode: int) -> tuple[int, str]:
    """(nav_state, name) of a (main, sub) pair; (-1, label) when it is no nav_state."""
    nav = MODE_TO_NAV_STATE.get((main_mode, sub_mode))
    if nav is None:
        return -1, mode_label(main_mode, sub_mode)
    return nav, NAV_STATE_NAMES[nav]


def nav_state_from_heartbeat(base_mode: int, custom_mode: int) -> tuple[int, str, int, int]:
    """(nav_state, name, main, sub) from a PX4 HEARTBEAT."""
    if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return -1, "UNKNOWN", 0, 0
    main, sub = unpack_custom_mode(custom_mode)
    nav, name = nav_state_from_mode(main, sub)
    return nav, name, main, sub


def nav_state_name(nav_state: int) -> str:
    return NAV_STATE_NAMES.get(nav_state, f"UNKNOWN({nav_state})")


def is_armed(base_mode: int) -> bool:
    return bool(base_mode & MAV_MODE_FLAG_SAFETY_ARMED)


# --- set_mode names -------------------------------------------------------------------------


@dataclass(frozen=True)
class ModeRequest:
    name: str  # canonical name (what the caller sees in replies)
    main_mode: int
    sub_mode: int
    nav_state: int


_SET_MODE: dict[str, tuple[int, int]] = {
    "MANUAL": (MAIN_MANUAL, 0),
    "STABILIZED": (MAIN_STABILIZED, 0),
    "ACRO": (MAIN_ACRO, 0),
    "ALTCTL": (MAIN_ALTCTL, 0),
    "POSCTL": (MAIN_POSCTL, SUB_POSCTL_POSCTL),
    "POSITION_SLOW": (MAIN_POSCTL, SUB_POSCTL_SLOW),
    "ALTITUDE_CRUISE": (MAIN_ALTITUDE_CRUISE, 0),
    "OFFBOARD": (MAIN_OFFBOARD, 0),
    "HOLD": (MAIN_AUTO, SUB_AUTO_LOITER),
    "MISSION": (MAIN_AUTO, SUB_AUTO_MISSION),
    "RETURN": (MAIN_AUTO, SUB_AUTO_RTL),
    "LAND": (MAIN_AUTO, SUB_AUTO_LAND),
    "TAKEOFF": (MAIN_AUTO, SUB_AUTO_TAKEOFF),
    "PRECLAND": (MAIN_AUTO, SUB_AUTO_PRECLAND),
    "FOLLOW_TARGET": (MAIN_AUTO, SUB_AUTO_FOLLOW_TARGET),
    "ORBIT": (MAIN_POSCTL, SUB_POSCTL_ORBIT),
}
_ALIASES: dict[str, str] = {
    "STAB": "STABILIZED",
    "STABILIZE": "STABILIZED",
    "ALTITUDE": "ALTCTL",
    "POSITION": "POSCTL",
    "LOITER": "HOLD",
    "AUTO_LOITER": "HOLD",
    "AUTO.LOITER": "HOLD",
    "RTL": "RETURN",
    "AUTO_RTL": "RETURN",
    "AUTO.RTL": "RETURN",
    "AUTO_LAND": "LAND",
    "AUTO.LAND": "LAND",
    "AUTO_MISSION": "MISSION",
    "AUTO.MISSION": "MISSION",
    "AUTO_TAKEOFF": "TAKEOFF",
    "AUTO.TAKEOFF": "TAKEOFF",
    "AUTO_PRECLAND": "PRECLAND",
    "AUTO_FOLLOW_TARGET": "FOLLOW_TARGET",
}
SET_MODE_NAMES: tuple[str, ...] = tuple(_SET_MODE)


def resolve_mode(name: str | None) -> ModeRequest | None:
    """The (main, sub) to request for a mode name (case-insensitive, common aliases); None if
    the name is not a PX4 mode a caller can ask for."""
    if not name or not isinstance(name, str):
        return None
    key = name.strip().upper().replace("-", "_").replace(" ", "_")
    key = _ALIASES.get(key, key)
    pair = _SET_MODE.get(key)
    if pair is None:
        return None
    nav = MODE_TO_NAV_STATE.get(pair, -1)
    return ModeRequest(key, pair[0], pair[1], nav)
