"""The bridge over PX4's MAVLink link: the byte pipes (transport), the receive path (inbound,
convert, link, sources, statustext), the send path (tx, setpoints), stream requests (streams),
the ground-station filter (gcs), the status and health (status), and the shell (bridge)."""
