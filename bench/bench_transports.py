"""px4_bridge's two transports side by side: MAVLink over UDP and uORB over PX4's Zenoh module.

For each transport in turn, a real bridge process (``--mavlink udpin:...`` or ``--uorb tcp/...``) and
a scripted PX4 in this process: over MAVLink it sends HIGHRES_IMU at 250 Hz and a 1 Hz HEARTBEAT as
UDP datagrams; over uORB it is a Zenoh client of the bridge's router that declares PX4's
liveliness tokens for its in-topics (offboard_control_mode, vehicle_attitude_setpoint,
vehicle_command) and puts sensor_combined at 250 Hz and vehicle_status at 2 Hz as CDR samples with
rmw_zenoh's attachment. The stack's side is a Zenoh peer session configured as every service's
(harness.processes.client). After the link is up and a warm-up, for ``--seconds``:

- inbound: PX4's send -> the ImuSample arriving on ``uav/1/sensors/imu``, matched by PX4 sample time;
- outbound: an AttitudeSetpoint put on ``uav/1/cmd/attitude_setpoint`` at 50 Hz (fresh ``t_us``,
  source "bench") -> the SET_ATTITUDE_TARGET datagram / vehicle_attitude_setpoint sample at PX4,
  matched by its thrust (setpoint k carries thrust 0.2 + k * 2e-5);
- CPU: the bridge process's utime + stime over the window (/proc/<pid>/stat), per wall second.

Every latency is one host clock (perf_counter_ns, this process) from just before the send call to
the first thing the receiving callback does; p50/p99/max in µs. The baseline in the same run, with
the same pacing and threads: a bare Zenoh put -> subscriber hop between two peer sessions over
loopback TCP, the same from a client to a router (PX4's Zenoh module to the bridge), and a bare UDP
sendto -> recv. ``bridge_added_p50_us`` subtracts the hops a transport's path holds from its p50
(MAVLink: UDP + Zenoh peer; uORB: Zenoh client/router + Zenoh peer).

    python bench/bench_transports.py [--seconds 20]      # JSON on stdout, a table on stderr
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import sys
import threading
import time
from collections.abc import Callable
from importlib import metadata
from pathlib import Path

import zenoh

from harness.processes import ServiceProcess, client, free_port_base, free_udp_port, stack_env, wait_until
from harness.uorb_peer import UorbPeer
from schemas import keys
from schemas.codec import decode, encode
from schemas.messages import AttitudeSetpoint, ImuSample
from services.px4 import mavlink as mav
from services.px4 import sitl as px4_sitl
from services.px4.modes import MAIN_AUTO, SUB_AUTO_LOITER, pack_custom_mode
from services.px4_bridge.uorb import Registry
from services.runtime import now_us
from services.runtime.config import UORB_PORT_OFFSET

RATE_HZ = 250.0
SETPOINT_HZ = 50.0
WARMUP_S = 2.0
BASELINE_N = 2000  # samples per baseline hop (the first 100 not counted)
# PX4 SITL's ports: never touched
FORBIDDEN = (range(px4_sitl.API_REMOTE_PORT_BASE, px4_sitl.API_REMOTE_PORT_BASE + 20),
             range(px4_sitl.GCS_PX4_PORT_BASE, px4_sitl.GCS_PX4_PORT_BASE + 11))
THRUST0, THRUST_STEP, THRUST_IDS = 0.2, 2e-5, 30_000  # the setpoint's id travels in its thrust
REG = Registry.default()
NO_SCOUTING = {"multicast": {"enabled": False}, "gossip": {"enabled": False}}


def pct(values: list[int], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, max(0, round(q / 100 * (len(s) - 1))))]


class Probe:
    """Send and receive stamps (perf_counter_ns) of one direction by sample id; sends count while ``on``."""

    def __init__(self) -> None:
        self.sent: dict[int, int] = {}
        self.recv: dict[int, int] = {}
        self.on = False

    def send(self, key: int, ns: int) -> None:
        if self.on:
            self.sent[key] = ns

    def got(self, key: int, ns: int) -> None:
        self.recv.setdefault(key, ns)

    def result(self) -> dict:
        lat = [self.recv[k] - ns for k, ns in self.sent.items() if k in self.recv]
        out = {"sent": len(self.sent), "lost": len(self.sent) - len(lat)}
        if lat:
            out.update(p50_us=round(pct(lat, 50) / 1e3, 1), p99_us=round(pct(lat, 99) / 1e3, 1),
                       max_us=round(max(lat) / 1e3, 1))
        return out


def pace(hz: float, fn: Callable[[int], None], stop: threading.Event, n: int | None = None) -> None:
    """fn(0), fn(1), ... at ``hz`` on an absolute schedule (no burst after a stall) until ``stop`` or n calls."""
    nxt, k = time.monotonic(), 0
    while not stop.is_set() and (n is None or k < n):
        fn(k)
        k += 1
        nxt += 1.0 / hz
        delay = nxt - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        elif delay < -0.05:
            nxt = time.monotonic()


def safe_port_base() -> int:
    while True:
        base = free_port_base()
        if not any(base + i in r for i in range(10) for r in FORBIDDEN):
            return base


def udp_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    assert not any(s.getsockname()[1] in r for r in FORBIDDEN)
    s.settimeout(0.1)
    return s


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def setpoint_id(thrust: float) -> int:
    return round((thrust - THRUST0) / THRUST_STEP)


# --- the scripted PX4s ----------------------------------------------------------------------------


class MavlinkPx4:
    """PX4's MAVLink API link: datagrams to the bridge's udpin port, SET_ATTITUDE_TARGET stamped on receipt."""

    periodic_every = round(RATE_HZ)  # HEARTBEAT at 1 Hz

    def __init__(self, bridge_port: int, imu: Probe, sp: Probe) -> None:
        self.sock, self.dst, self.imu, self.sp = udp_socket(), ("127.0.0.1", bridge_port), imu, sp
        self.enc = mav.MAVLink(None, 1, 1)
        self.dec = mav.MAVLink(None, 1, 1)
        self.dec.robust_parsing = True
        self._closed = False
        self._rx = threading.Thread(target=self._rx_loop, daemon=True)
        self._rx.start()

    def _pack(self, msg) -> bytes:
        buf = msg.pack(self.enc)
        self.enc.seq = (self.enc.seq + 1) & 0xFF  # pack() leaves the sequence to the sender
        return buf

    def send_imu(self, t_us: int) -> None:
        # fields_updated 0x3F: accel and gyro only, as sensor_combined (with PX4's pressure bits the bridge
        # would also publish a BaroAltitude per sample, work the uORB side does not do)
        buf = self._pack(self.enc.highres_imu_encode(t_us, -0.03, 0.07, -9.82, 0.01, -0.01, 0.005, 0.2, 0.0, 0.4,
                                                     955.8, 0.0, 489.8, 25.0, 0x3F, 0))
        self.imu.send(t_us, time.perf_counter_ns())
        self.sock.sendto(buf, self.dst)

    def periodic(self, t_us: int) -> None:
        self.sock.sendto(self._pack(self.enc.heartbeat_encode(
            2, mav.MAV_AUTOPILOT_PX4, 0x1D, pack_custom_mode(MAIN_AUTO, SUB_AUTO_LOITER), 3)), self.dst)

    def _rx_loop(self) -> None:
        while not self._closed:
            try:
                data = self.sock.recv(2048)
            except (TimeoutError, OSError):
                continue
            ns = time.perf_counter_ns()
            for m in self.dec.parse_buffer(data) or []:
                if m.get_type() == "SET_ATTITUDE_TARGET":
                    self.sp.got(setpoint_id(m.thrust), ns)

    def close(self) -> None:
        self._closed = True
        self._rx.join(1.0)
        self.sock.close()


class UorbPx4:
    """PX4's Zenoh module (harness/uorb_peer.py): a client of the bridge's router with PX4's
    tokens, sensor_combined and vehicle_status out, its in-key subscriptions timed."""

    periodic_every = round(RATE_HZ / 2)  # vehicle_status at 2 Hz

    def __init__(self, locator: str, imu: Probe, sp: Probe) -> None:
        self.imu, self.sp = imu, sp
        self.sc, self.att = REG.codec("SensorCombined"), REG.codec("VehicleAttitudeSetpoint")
        self.peer = UorbPeer(locator, on_in=self._on_in)

    def send_imu(self, t_us: int) -> None:
        payload = self.sc.encode({"timestamp": t_us, "gyro_rad": (0.01, -0.01, 0.005), "gyro_integral_dt": 4000,
                                  "accelerometer_m_s2": (-0.03, 0.07, -9.82), "accelerometer_integral_dt": 4000})
        self.imu.send(t_us, time.perf_counter_ns())
        self.peer.publish("sensor_combined", "SensorCombined", {"timestamp": t_us}, raw=payload)

    def periodic(self, t_us: int) -> None:
        self.peer.status(t_us)

    def _on_in(self, topic: str, ns: int, payload: bytes) -> None:
        if topic == "vehicle_attitude_setpoint":
            self.sp.got(setpoint_id(-self.att.decode(payload)["thrust_body"][2]), ns)

    def close(self) -> None:
        self.peer.close()


# --- one transport --------------------------------------------------------------------------------


def run_transport(kind: str, seconds: float) -> dict:
    base = safe_port_base()
    if kind == "mavlink":
        port = free_udp_port()
        assert not any(port in r for r in FORBIDDEN)
        link_args = ["--mavlink", f"udpin:127.0.0.1:{port}", "--no-stream-requests"]
        make_px4 = lambda imu, sp: MavlinkPx4(port, imu, sp)  # noqa: E731
    else:
        locator = f"tcp/127.0.0.1:{base + UORB_PORT_OFFSET}"
        link_args = ["--uorb", locator]
        make_px4 = lambda imu, sp: UorbPx4(locator, imu, sp)  # noqa: E731
    bridge = ServiceProcess.module("services.px4_bridge", *link_args,
                                   env=stack_env(base, FLIGHTSTACK_LOG_LEVEL="WARNING"))
    imu, sp, stop = Probe(), Probe(), threading.Event()
    status: list = []
    px4 = None
    threads: list[threading.Thread] = []

    def start(hz: float, fn: Callable[[int], None]) -> None:
        threads.append(threading.Thread(target=pace, args=(hz, fn, stop), daemon=True))
        threads[-1].start()

    try:
        with client(base, name="bench") as c:
            def on_imu(sample: zenoh.Sample) -> None:
                ns = time.perf_counter_ns()
                imu.got(decode(ImuSample, sample.payload.to_bytes()).t_us, ns)

            c.session.declare_subscriber(c.key(keys.IMU), on_imu)
            c.subscribe(keys.VEHICLE_STATUS, status.append)
            time.sleep(1.0)  # the bridge's session joins the mesh
            px4 = make_px4(imu, sp)
            boot = time.monotonic()

            def px4_tick(k: int) -> None:
                t_us = 1_000_000 + int((time.monotonic() - boot) * 1e6)  # PX4's boot clock
                if k % px4.periodic_every == 0:
                    px4.periodic(t_us)
                px4.send_imu(t_us)

            pub = c.session.declare_publisher(c.key(keys.ATTITUDE_SETPOINT))

            def setpoint(k: int) -> None:
                i = k % THRUST_IDS
                payload = encode(AttitudeSetpoint(t_us=now_us(), q_wxyz=(1.0, 0.0, 0.0, 0.0),
                                                  thrust=THRUST0 + i * THRUST_STEP, source="bench"))
                sp.send(i, time.perf_counter_ns())
                pub.put(payload)

            start(RATE_HZ, px4_tick)
            try:
                wait_until(lambda: status and status[-1].link_up, 20, f"the {kind} link up")
            except AssertionError:
                sys.stderr.write(bridge.output()[-3000:])
                raise
            start(SETPOINT_HZ, setpoint)
            time.sleep(WARMUP_S)
            imu.on = sp.on = True
            c0, w0 = cpu_seconds(bridge.proc.pid), time.monotonic()
            time.sleep(seconds)
            imu.on = sp.on = False
            cpu = (cpu_seconds(bridge.proc.pid) - c0) / (time.monotonic() - w0)
            time.sleep(0.5)  # the last samples arrive
            st = status[-1]
    finally:
        stop.set()
        for t in threads:
            t.join(2.0)
        if px4 is not None:
            px4.close()
        bridge.stop()
    return {"inbound_imu": imu.result(), "outbound_attitude_setpoint": sp.result(),
            "bridge_cpu_s_per_s": round(cpu, 4),
            "gate": {"forwarded": st.setpoints_forwarded, "rejections": dict(st.setpoint_rejections)},
            "bridge_link": {"received": st.link.received, "seq_gaps": st.link.seq_gaps,
                            "parse_errors": st.link.parse_errors}}


# --- baselines ------------------------------------------------------------------------------------


def hop(put: Callable[[bytes], None], probe: Probe, size: int) -> dict:
    """BASELINE_N payloads (their index in the first 8 bytes) through ``put`` at RATE_HZ; the receiver
    calls ``probe.got``."""
    def send(k: int) -> None:
        payload = k.to_bytes(8, "little") + bytes(size - 8)
        probe.on = k >= 100
        probe.send(k, time.perf_counter_ns())
        put(payload)

    pace(RATE_HZ, send, threading.Event(), BASELINE_N)
    time.sleep(0.3)
    return probe.result()


def zenoh_hop(size: int, listener: str, dialer: str) -> dict:
    """Put on the dialing session -> subscriber callback on the listening one: peer -> peer as on the
    mesh, client -> router as PX4's Zenoh module to the bridge's router."""
    ep = f"tcp/127.0.0.1:{safe_port_base() + 1}"
    a, b = (zenoh.open(zenoh.Config.from_json5(json.dumps({"mode": mode, "scouting": NO_SCOUTING, **c})))
            for mode, c in ((listener, {"listen": {"endpoints": [ep]}}), (dialer, {"connect": {"endpoints": [ep]}})))
    probe = Probe()

    def on_sample(s: zenoh.Sample) -> None:
        ns = time.perf_counter_ns()
        probe.got(int.from_bytes(s.payload.to_bytes()[:8], "little"), ns)

    a.declare_subscriber("bench/hop", on_sample)
    pub = b.declare_publisher("bench/hop")
    time.sleep(1.0)  # the sessions connect and learn the subscription
    try:
        return hop(pub.put, probe, size)
    finally:
        a.close()
        b.close()


def udp_hop(size: int) -> dict:
    """sendto -> recv returning in a receiver thread, loopback."""
    rx, tx = udp_socket(), udp_socket()
    probe, done = Probe(), threading.Event()

    def recv() -> None:
        while not done.is_set():
            try:
                data = rx.recv(2048)
            except (TimeoutError, OSError):
                continue
            probe.got(int.from_bytes(data[:8], "little"), time.perf_counter_ns())

    t = threading.Thread(target=recv, daemon=True)
    t.start()
    try:
        return hop(lambda payload: tx.sendto(payload, rx.getsockname()), probe, size)
    finally:
        done.set()
        t.join(1.0)
        rx.close()
        tx.close()


def machine() -> dict:
    model = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                  if line.startswith("model name")), platform.processor())
    return {"cores": os.cpu_count(), "cores_usable": len(os.sched_getaffinity(0)), "cpu": model,
            "loadavg_1m_at_start": round(os.getloadavg()[0], 2), "kernel": platform.release(),
            "python": platform.python_version(), "zenoh": metadata.version("eclipse-zenoh")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="measurement window per transport (default 20)")
    args = ap.parse_args(argv)
    doc: dict = {"rate_hz": round(RATE_HZ), "setpoint_hz": round(SETPOINT_HZ), "seconds": args.seconds,
                 "machine": machine()}
    for kind in ("mavlink", "uorb"):
        doc[kind] = run_transport(kind, args.seconds)
    imu_size = len(encode(ImuSample(t_us=1, accel_m_s2=(0.0, 0.0, -9.81), gyro_rad_s=(0.0, 0.0, 0.0),
                                    accel_dt_s=0.004, gyro_dt_s=0.004)))
    base = doc["baseline"] = {"zenoh_peer_hop": zenoh_hop(imu_size, "peer", "peer"),
                              "zenoh_client_router_hop": zenoh_hop(imu_size, "router", "client"),
                              "udp_hop": udp_hop(64)}
    z, zc, u = (base[k].get("p50_us", 0.0) for k in ("zenoh_peer_hop", "zenoh_client_router_hop", "udp_hop"))
    base["payload_bytes"] = {"zenoh": imu_size, "udp": 64}
    for kind, floor in (("mavlink", z + u), ("uorb", z + zc)):
        doc[kind]["bridge_added_p50_us"] = {d: round(doc[kind][d]["p50_us"] - floor, 1) for d in
                                            ("inbound_imu", "outbound_attitude_setpoint") if "p50_us" in doc[kind][d]}
    print(json.dumps(doc, indent=2))

    def cells(r: dict) -> str:
        return " ".join(f"{r.get(k, float('nan')):>8.1f}" for k in ("p50_us", "p99_us", "max_us")) + \
            f" {r['lost']:>5}/{r['sent']:<5}"
    log = sys.stderr.write
    log(f"\n{'':<9}{'inbound IMU p50/p99/max us, lost':>40}{'outbound setpoint p50/p99/max us, lost':>42}  cpu\n")
    for kind in ("mavlink", "uorb"):
        r = doc[kind]
        log(f"{kind:<9}{cells(r['inbound_imu']):>40}{cells(r['outbound_attitude_setpoint']):>42}"
            f"  {r['bridge_cpu_s_per_s']:.3f}\n")
    for name, r in doc["baseline"].items():
        if name != "payload_bytes":
            log(f"{name:<24} p50 {r['p50_us']:.1f} us  p99 {r['p99_us']:.1f} us\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
