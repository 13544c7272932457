"""px4_bridge: PX4 MAVLink <-> Zenoh, with the setpoint safety gate (see app.py)."""
