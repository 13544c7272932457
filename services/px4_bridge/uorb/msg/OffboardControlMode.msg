# From PX4/PX4-Autopilot msg/OffboardControlMode.msg @ 88be86749cc594c69329d94a6ce2573d793cc176; BSD-3-Clause, Copyright (c) PX4 Development Team.
# Fields match the RIHS01 hash PX4 v1.17.0-alpha1-755-g02e73e3b6f advertises (tests/test_uorb_codec.py).

# Off-board control mode

uint64 timestamp		# time since system start (microseconds)

bool position
bool velocity
bool acceleration
bool attitude
bool body_rate
bool thrust_and_torque
bool direct_actuator
