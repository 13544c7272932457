"""The stack's services: px4_bridge, estimator, controller, sim, recorder; the shared runtime
and the one CLI (``flightstack``)."""

__version__ = "0.1.0"
