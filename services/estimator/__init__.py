"""The estimator: the project's original EKF (roll, pitch, yaw rate, z, vz) done right.

``ekf.py`` is the pure filter (models ``seed`` and ``default``), ``models.py`` its parameters
and flags, ``config.py`` the service configuration, ``app.py`` the Zenoh service.
"""
