"""What the stack knows of PX4 itself, shared by the bridge, the sim, the tools and the tests:
its modes (``modes``), the MAVLink vocabulary it speaks (``mavlink``), its boot clock as a host
sees it (``clock``), and how a PX4 SITL build is started on an instance's ports (``sitl``)."""
