"""``flightstack``: the command line (main), ``up`` (the stack from compose.yaml as local
processes), the small tools (tools) and ``sitl`` (the main job: a flight and its report)."""
