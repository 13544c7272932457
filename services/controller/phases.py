"""The sequencer's phases by name, and the groups its parts ask about (pure: names only).

The phase table itself (what each phase does, the transitions) is ``sequencer.py``; the phases
live here so that its parts (``pilot.py``) can be told the phase without importing the table.
"""

from __future__ import annotations

from enum import StrEnum


class Phase(StrEnum):
    WAIT_LINK = "WAIT_LINK"
    WAIT_ESTIMATE = "WAIT_ESTIMATE"
    STREAM = "STREAM"
    REQUEST_OFFBOARD = "REQUEST_OFFBOARD"
    ARM = "ARM"
    MISSION = "MISSION"
    LAND = "LAND"
    DISARM = "DISARM"
    DONE = "DONE"
    FAILSAFE = "FAILSAFE"
    ABORTED = "ABORTED"


PRE_ARM = (Phase.WAIT_LINK, Phase.WAIT_ESTIMATE, Phase.STREAM, Phase.REQUEST_OFFBOARD, Phase.ARM)
FLIGHT = (Phase.MISSION, Phase.LAND)
