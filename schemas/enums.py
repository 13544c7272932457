"""The contract's enumerations: what a vehicle's state means, without MAVLink or PX4 code.

Values are the autopilot's own, so a number on the wire is the number PX4 sends:

- :class:`LandedState` is MAVLink's MAV_LANDED_STATE (common.xml; PX4 fills it from its land
  detector, src/modules/mavlink/streams/EXTENDED_SYS_STATE.hpp);
- :class:`NavState` is PX4's ``vehicle_status.nav_state`` (msg/versioned/VehicleStatus.msg).

``VehicleStatus.landed_state`` is a :class:`LandedState`; ``nav_state`` stays an int (PX4 may add
states; an unknown one is -1 with its name "UNKNOWN") that compares equal to :class:`NavState`.
"""

from __future__ import annotations

from enum import IntEnum


class LandedState(IntEnum):
    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4

    @classmethod
    def of(cls, value: int) -> LandedState:
        """The landed state of a raw value; UNDEFINED for one MAVLink does not define."""
        try:
            return cls(value)
        except ValueError:
            return cls.UNDEFINED


class NavState(IntEnum):
    MANUAL = 0
    ALTCTL = 1
    POSCTL = 2
    AUTO_MISSION = 3
    AUTO_LOITER = 4
    AUTO_RTL = 5
    POSITION_SLOW = 6
    ALTITUDE_CRUISE = 8
    ACRO = 10
    DESCEND = 12
    TERMINATION = 13
    OFFBOARD = 14
    STAB = 15
    AUTO_TAKEOFF = 17
    AUTO_LAND = 18
    AUTO_FOLLOW_TARGET = 19
    AUTO_PRECLAND = 20
    ORBIT = 21
    AUTO_VTOL_TAKEOFF = 22
    EXTERNAL1 = 23
    EXTERNAL2 = 24
    EXTERNAL3 = 25
    EXTERNAL4 = 26
    EXTERNAL5 = 27
    EXTERNAL6 = 28
    EXTERNAL7 = 29
    EXTERNAL8 = 30
