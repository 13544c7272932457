"""PX4 mode tables: nav_state names, custom_mode packing, set_mode names
(PX4's src/modules/commander/px4_custom_mode.h)."""

from __future__ import annotations

import pytest

from services.px4 import modes


def test_nav_state_numbers_match_px4():
    expected = {0: "MANUAL", 1: "ALTCTL", 2: "POSCTL", 3: "AUTO_MISSION", 4: "AUTO_LOITER", 5: "AUTO_RTL",
                6: "POSITION_SLOW", 8: "ALTITUDE_CRUISE", 10: "ACRO", 12: "DESCEND", 13: "TERMINATION",
                14: "OFFBOARD", 15: "STAB", 17: "AUTO_TAKEOFF", 18: "AUTO_LAND", 19: "AUTO_FOLLOW_TARGET",
                20: "AUTO_PRECLAND", 21: "ORBIT", 22: "AUTO_VTOL_TAKEOFF", 23: "EXTERNAL1", 30: "EXTERNAL8"}
    for nav, name in expected.items():
        assert modes.nav_state_name(nav) == name
    for unused in (7, 9, 11, 16):
        assert unused not in modes.NAV_STATE_NAMES
    # an easy mistake: 14 is OFFBOARD, not POSCTL
    assert modes.nav_state_name(14) == "OFFBOARD" and modes.nav_state_name(2) == "POSCTL"


@pytest.mark.parametrize(("custom_mode", "base_mode", "name", "armed"), [
    (0x03040000, 0x1D, "AUTO_LOITER", False),  # idle on the ground in Hold (observed on SITL)
    (0x00060000, 0x91, "OFFBOARD", True),  # armed in offboard
    (0x05040000, 0x9D, "AUTO_RTL", True),
    (0x06040000, 0x9D, "AUTO_LAND", True),
    (0x00030000, 0x1D, "POSCTL", False),
    (0x02030000, 0x1D, "POSITION_SLOW", False),
    (0x00070000, 0x1D, "STAB", False),
])
def test_observed_heartbeats_decode_to_names(custom_mode, base_mode, name, armed):
    nav, got, main, sub = modes.nav_state_from_heartbeat(base_mode, custom_mode)
    assert got == name
    assert modes.NAV_STATE_NAMES[nav] == name
    assert modes.pack_custom_mode(main, sub) == custom_mode
    assert modes.is_armed(base_mode) is armed


def test_packing_is_main_shift_16_sub_shift_24_and_round_trips():
    assert modes.pack_custom_mode(4, 3) == 0x03040000
    assert modes.pack_custom_mode(6) == 0x00060000
    for main in range(1, 12):
        for sub in range(0, 19):
            assert modes.unpack_custom_mode(modes.pack_custom_mode(main, sub)) == (main, sub)
    with pytest.raises(ValueError):
        modes.pack_custom_mode(256, 0)


def test_every_nav_state_round_trips_through_custom_mode_except_descend():
    for nav, (main, sub) in modes.NAV_STATE_TO_MODE.items():
        back, _ = modes.nav_state_from_mode(main, sub)
        assert back == (18 if nav == 12 else nav)


def test_custom_mode_without_the_custom_flag_is_unknown():
    assert modes.nav_state_from_heartbeat(0x00, 0x00060000)[1] == "UNKNOWN"


def test_unknown_pairs_get_a_readable_label_not_a_number():
    nav, name = modes.nav_state_from_mode(4, 1)
    assert nav == -1 and name == "AUTO_READY"
    nav, name = modes.nav_state_from_mode(42, 0)
    assert nav == -1 and "42" in name


@pytest.mark.parametrize(("name", "main", "sub", "canonical"), [
    ("OFFBOARD", 6, 0, "OFFBOARD"),
    ("hold", 4, 3, "HOLD"),
    ("LOITER", 4, 3, "HOLD"),
    ("LAND", 4, 6, "LAND"),
    ("RETURN", 4, 5, "RETURN"),
    ("rtl", 4, 5, "RETURN"),
    ("POSCTL", 3, 0, "POSCTL"),
    ("position", 3, 0, "POSCTL"),
    ("ALTCTL", 2, 0, "ALTCTL"),
    ("MANUAL", 1, 0, "MANUAL"),
    ("STABILIZED", 7, 0, "STABILIZED"),
    ("ACRO", 5, 0, "ACRO"),
    ("MISSION", 4, 4, "MISSION"),
    ("TAKEOFF", 4, 2, "TAKEOFF"),
    ("auto.loiter", 4, 3, "HOLD"),
])
def test_set_mode_names(name, main, sub, canonical):
    req = modes.resolve_mode(name)
    assert req is not None
    assert (req.main_mode, req.sub_mode, req.name) == (main, sub, canonical)


@pytest.mark.parametrize("bad", [None, "", "FLY", "14", "OFFBOARDX", 3])
def test_bad_mode_names_resolve_to_none(bad):
    assert modes.resolve_mode(bad) is None
