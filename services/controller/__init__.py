"""The controller: cascaded altitude control and the offboard sequencer that gets PX4 flying.

Pure core: ``pid`` (PID), ``altitude`` (the cascade, position hold, quaternions), ``mission``
(declarative missions), ``sequencer`` (the offboard state machine). Shell: ``app`` (the Zenoh
service and :func:`services.controller.app.run_mission`).
"""
