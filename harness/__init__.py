"""What tests and benchmarks share, and nothing a deployed stack needs.

- :mod:`harness.processes`: real service processes on hermetic ports (``ServiceProcess``,
  ``stack_env``, ``client``, ``wait_until``, ``Collector``);
- :mod:`harness.vehicle_model`: the one scripted PX4 (commander latches and verdicts, heartbeat
  view, vertical point mass, land detector, auto-disarm), pure; every PX4 fake wraps it;
- :mod:`harness.px4_peer`: that PX4 speaking MAVLink 2 over real UDP (the bridge's tests);
- :mod:`harness.estimator_reference`: dense references of the EKF written from the equations.
"""
