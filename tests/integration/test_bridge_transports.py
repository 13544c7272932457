"""The bridge on the other links a real vehicle uses: a serial port (a pty standing in for the
flight controller's USB/UART) and TCP, each with the scripted PX4 peer and a command round trip;
TCP also shows the bridge reconnecting by itself after the connection drops."""

from __future__ import annotations

from harness.processes import Collector, ServiceProcess, client, free_port_base, stack_env, wait_until
from harness.px4_peer import PtyIO, Px4Peer, TcpServerIO
from schemas import keys
from schemas.messages import VehicleCommandRequest


def _run(link_args: list[str], io, after_up=None) -> None:
    base = free_port_base()
    env = stack_env(base)
    peer = Px4Peer(io=io, rates={"HIGHRES_IMU": 50.0}).start()
    bridge = ServiceProcess.module("services.px4_bridge", *link_args, env=env)
    try:
        with client(base) as c:
            status, imu = Collector(), Collector()
            c.subscribe(keys.VEHICLE_STATUS, status)
            c.subscribe(keys.IMU, imu)
            wait_until(lambda: status.snapshot() and status.snapshot()[-1].link_up, 20, "link up")
            wait_until(lambda: peer.rates["HIGHRES_IMU"] == 250.0, 10, "stream rates requested over the link")
            wait_until(lambda: len(imu) > 50, 10, "IMU samples on Zenoh")
            r = c.query(keys.VEHICLE_COMMAND, VehicleCommandRequest(command="set_mode", mode="HOLD"), 10)
            assert r.ok, r.message
            assert all(h.msg.type == 6 for h in peer.records("HEARTBEAT"))
            if after_up is not None:
                after_up(peer, status, c)
    except BaseException:
        print(bridge.output()[-4000:])
        raise
    finally:
        try:
            bridge.stop()
        finally:
            peer.stop()


def test_serial_link_on_a_pty():
    io = PtyIO()
    _run(["--serial", f"{io.device}:921600"], io)


def test_tcp_link_and_reconnect_after_the_connection_drops():
    io = TcpServerIO()

    def drop_and_recover(peer, status, c):
        assert io.accepted == 1
        io.drop()
        wait_until(lambda: io.accepted == 2, 15, "the bridge connecting again")
        wait_until(lambda: status.snapshot()[-1].link_up, 10, "link up again")
        r = c.query(keys.VEHICLE_COMMAND, VehicleCommandRequest(command="get_param", param_name="NAV_RCL_ACT"), 10)
        assert r.ok and r.param_value == 2.0, r.message

    _run(["--tcp", f"127.0.0.1:{io.port}"], io, drop_and_recover)
