"""SITL plant + emulated PX4: a simulated quadrotor behind PX4 SITL's MAVLink API link.

``batch.BatchSim`` drives the pure core (``dynamics``, ``sensors``, ``autopilot``) without sockets;
``app`` is the real-time MAVLink shell (``python -m services.sim``)."""
