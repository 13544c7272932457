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

from schemas.enums import NavState

# --- nav_state ------------------------------------------------------------------------------

NAV_STATE_NAMES: dict[int, str] = {s.value: s.name for s in NavState}

# by name (schemas.enums.NavState is the one table of the numbers)
NAV_MANUAL = NavState.MANUAL
NAV_ALTCTL = NavState.ALTCTL
NAV_POSCTL = NavState.POSCTL
NAV_AUTO_MISSION = NavState.AUTO_MISSION
NAV_AUTO_LOITER = NavState.AUTO_LOITER
NAV_AUTO_RTL = NavState.AUTO_RTL
NAV_POSITION_SLOW = NavState.POSITION_SLOW
NAV_ALTITUDE_CRUISE = NavState.ALTITUDE_CRUISE
NAV_ACRO = NavState.ACRO
NAV_DESCEND = NavState.DESCEND
NAV_TERMINATION = NavState.TERMINATION
NAV_OFFBOARD = NavState.OFFBOARD
NAV_STAB = NavState.STAB
NAV_AUTO_TAKEOFF = NavState.AUTO_TAKEOFF
NAV_AUTO_LAND = NavState.AUTO_LAND
NAV_AUTO_FOLLOW_TARGET = NavState.AUTO_FOLLOW_TARGET
NAV_AUTO_PRECLAND = NavState.AUTO_PRECLAND
NAV_ORBIT = NavState.ORBIT
NAV_AUTO_VTOL_TAKEOFF = NavState.AUTO_VTOL_TAKEOFF
NAV_EXTERNAL1 = NavState.EXTERNAL1  # .. EXTERNAL8 = 30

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
    NAV_MANUAL: (MAIN_MANUAL, 0),
    NAV_ALTCTL: (MAIN_ALTCTL, 0),
    NAV_POSCTL: (MAIN_POSCTL, SUB_POSCTL_POSCTL),
    NAV_AUTO_MISSION: (MAIN_AUTO, SUB_AUTO_MISSION),
    NAV_AUTO_LOITER: (MAIN_AUTO, SUB_AUTO_LOITER),
    NAV_AUTO_RTL: (MAIN_AUTO, SUB_AUTO_RTL),
    NAV_POSITION_SLOW: (MAIN_POSCTL, SUB_POSCTL_SLOW),
    NAV_ALTITUDE_CRUISE: (MAIN_ALTITUDE_CRUISE, 0),
    NAV_ACRO: (MAIN_ACRO, 0),
    NAV_DESCEND: (MAIN_AUTO, SUB_AUTO_LAND),  # DESCEND is reported as AUTO/LAND
    NAV_TERMINATION: (MAIN_TERMINATION, 0),
    NAV_OFFBOARD: (MAIN_OFFBOARD, 0),
    NAV_STAB: (MAIN_STABILIZED, 0),
    NAV_AUTO_TAKEOFF: (MAIN_AUTO, SUB_AUTO_TAKEOFF),
    NAV_AUTO_LAND: (MAIN_AUTO, SUB_AUTO_LAND),
    NAV_AUTO_FOLLOW_TARGET: (MAIN_AUTO, SUB_AUTO_FOLLOW_TARGET),
    NAV_AUTO_PRECLAND: (MAIN_AUTO, SUB_AUTO_PRECLAND),
    NAV_ORBIT: (MAIN_POSCTL, SUB_POSCTL_ORBIT),
    NAV_AUTO_VTOL_TAKEOFF: (MAIN_AUTO, SUB_AUTO_VTOL_TAKEOFF),
    **{NAV_EXTERNAL1 + i: (MAIN_AUTO, SUB_AUTO_EXTERNAL1 + i) for i in range(8)},
}
# The inverse; where two nav_states share a pair (DESCEND, AUTO_LAND) the real one wins.
MODE_TO_NAV_STATE: dict[tuple[int, int], int] = {
    pair: nav for nav, pair in NAV_STATE_TO_MODE.items() if nav != NAV_DESCEND
}

# HEARTBEAT.base_mode flags (MAVLink common.xml MAV_MODE_FLAG; written out so that the controller's
# mode reading needs no pymavlink; tests/unit/schemas/test_schemas.py checks them against it)
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_AUTO_ENABLED = 4
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_MANUAL_INPUT_ENABLED = 64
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


NAV_EXTERNAL_MODES = frozenset(range(NAV_EXTERNAL1, NAV_EXTERNAL1 + 8))

# The modes in which PX4 lands the vehicle: its landed state says LANDING in them
# (src/modules/mavlink/streams/EXTENDED_SYS_STATE.hpp), and its land detector's stages follow
LANDING_NAV_STATES = frozenset({NAV_AUTO_LAND, NAV_AUTO_PRECLAND, NAV_DESCEND})

# The names PX4's commander puts in its texts, e.g. "Switching to Position is currently not
# available" (src/modules/commander/ModeUtil/ui.hpp, mode_util::nav_state_names).
NAV_STATE_DISPLAY_NAMES: dict[int, str] = {
    NAV_MANUAL: "Manual",
    NAV_ALTCTL: "Altitude",
    NAV_POSCTL: "Position",
    NAV_AUTO_MISSION: "Mission",
    NAV_AUTO_LOITER: "Hold",
    NAV_AUTO_RTL: "Return",
    NAV_POSITION_SLOW: "Position Slow",
    NAV_ALTITUDE_CRUISE: "Altitude Cruise",
    NAV_ACRO: "Acro",
    NAV_DESCEND: "Descend",
    NAV_TERMINATION: "Termination",
    NAV_OFFBOARD: "Offboard",
    NAV_STAB: "Stabilized",
    NAV_AUTO_TAKEOFF: "Takeoff",
    NAV_AUTO_LAND: "Land",
    NAV_AUTO_FOLLOW_TARGET: "Follow Target",
    NAV_AUTO_PRECLAND: "Precision Landing",
    NAV_ORBIT: "Orbit",
    NAV_AUTO_VTOL_TAKEOFF: "VTOL Takeoff",
    **{NAV_EXTERNAL1 + i: f"External {i + 1}" for i in range(8)},
}

# Mode requirements (src/modules/commander/ModeUtil/mode_requirements.cpp): the modes that need
# manual control (RC or MAVLink joystick) to arm or run, and the modes PX4 never arms in.
MODES_NEED_MANUAL_CONTROL = frozenset({NAV_MANUAL, NAV_ALTCTL, NAV_ALTITUDE_CRUISE, NAV_POSCTL, NAV_POSITION_SLOW,
                                       NAV_ACRO, NAV_STAB})
MODES_PREVENT_ARMING = frozenset({NAV_AUTO_RTL, NAV_DESCEND, NAV_TERMINATION, NAV_AUTO_LAND, NAV_AUTO_FOLLOW_TARGET,
                                  NAV_AUTO_PRECLAND, NAV_ORBIT})

# What the commander does with MAV_CMD_DO_SET_MODE (src/modules/commander/Commander.cpp,
# VEHICLE_CMD_DO_SET_MODE). It is not the inverse of NAV_STATE_TO_MODE: POSCTL with any sub mode
# but SLOW is Position (ORBIT is entered by DO_ORBIT only), AUTO without a sub mode is Mission,
# AUTO/READY and AUTO/VTOL_TAKEOFF are refused ("Unsupported auto mode"), and a main mode the
# commander does not handle (RATTITUDE_LEGACY, SIMPLE, TERMINATION) is ACCEPTED with no change.
SET_MODE_IGNORED = -1
SET_MODE_UNSUPPORTED = -2
_SET_MODE_AUTO_SUBS: dict[int, int] = {
    SUB_AUTO_LOITER: NAV_AUTO_LOITER,
    SUB_AUTO_MISSION: NAV_AUTO_MISSION,
    SUB_AUTO_RTL: NAV_AUTO_RTL,
    SUB_AUTO_TAKEOFF: NAV_AUTO_TAKEOFF,
    SUB_AUTO_LAND: NAV_AUTO_LAND,
    SUB_AUTO_FOLLOW_TARGET: NAV_AUTO_FOLLOW_TARGET,
    SUB_AUTO_PRECLAND: NAV_AUTO_PRECLAND,
    **{SUB_AUTO_EXTERNAL1 + i: NAV_EXTERNAL1 + i for i in range(8)},
}
_SET_MODE_MAINS: dict[int, int] = {
    MAIN_MANUAL: NAV_MANUAL,
    MAIN_ALTCTL: NAV_ALTCTL,
    MAIN_ACRO: NAV_ACRO,
    MAIN_STABILIZED: NAV_STAB,
    MAIN_OFFBOARD: NAV_OFFBOARD,
    MAIN_ALTITUDE_CRUISE: NAV_ALTITUDE_CRUISE,  # v1.17
}


def set_mode_target(base_mode: int, main_mode: int, sub_mode: int) -> int:
    """The nav_state PX4's commander asks UserModeIntention for on DO_SET_MODE(base, main, sub),
    SET_MODE_IGNORED (acked ACCEPTED, nothing changes) or SET_MODE_UNSUPPORTED (refused)."""
    if base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        if main_mode == MAIN_POSCTL:
            return NAV_POSITION_SLOW if sub_mode == SUB_POSCTL_SLOW else NAV_POSCTL
        if main_mode == MAIN_AUTO:
            if sub_mode == 0:
                return NAV_AUTO_MISSION
            return _SET_MODE_AUTO_SUBS.get(sub_mode, SET_MODE_UNSUPPORTED)
        return _SET_MODE_MAINS.get(main_mode, SET_MODE_IGNORED)
    # without the custom-mode flag the base mode flags pick the mode
    if base_mode & MAV_MODE_FLAG_AUTO_ENABLED:
        return NAV_AUTO_MISSION
    if base_mode & MAV_MODE_FLAG_MANUAL_INPUT_ENABLED:
        if base_mode & MAV_MODE_FLAG_GUIDED_ENABLED:
            return NAV_POSCTL
        if base_mode & MAV_MODE_FLAG_STABILIZE_ENABLED:
            return NAV_STAB
        return NAV_MANUAL
    return SET_MODE_IGNORED
