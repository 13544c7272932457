# From PX4/PX4-Autopilot msg/PositionSetpointTriplet.msg @ 871bfa38e456780ec0b652bbb5e3f2ceb3e3c482; BSD-3-Clause, Copyright (c) PX4 Development Team.
# Fields match the RIHS01 hash PX4 v1.17.0-alpha1-755-g02e73e3b6f advertises (tests/test_uorb_codec.py).

# Global position setpoint triplet in WGS84 coordinates.
# This are the three next waypoints (or just the next two or one).

uint64 timestamp		# time since system start (microseconds)

PositionSetpoint previous
PositionSetpoint current
PositionSetpoint next
