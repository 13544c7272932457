"""What tests and benchmarks share, and nothing a deployed stack needs.

- :mod:`harness.processes`: real service processes on hermetic ports (``ServiceProcess``,
  ``stack_env``, ``client``, ``wait_until``, ``Collector``);
- :mod:`harness.px4_peer`: a scripted PX4 speaking MAVLink 2 over real UDP;
- :mod:`harness.estimator_reference`: dense references of the EKF written from the equations.
"""
