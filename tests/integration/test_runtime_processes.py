"""The shared runtime between real processes: typed messages, counted rejections, liveliness,
clean SIGTERM. The peer is tests/support/echo_service.py, a real service on the runtime."""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

import pytest

from harness.processes import Collector, ServiceProcess, client, free_port_base, stack_env, wait_until
from schemas import keys
from schemas.messages import ImuSample, ServiceStatus
from services.runtime import ConfigError, build_config
from tests.support.echo_service import ECHO


def _imu(i: int) -> ImuSample:
    return ImuSample(t_us=1000 * i, accel_m_s2=(0.0, 0.0, -9.81), gyro_rad_s=(0.01 * i, 0.0, 0.0),
                     accel_dt_s=0.004, gyro_dt_s=0.004)


def _echo(base: int, *extra: str) -> ServiceProcess:
    # "aux" is the mesh's spare slot, so the test client (which only connects) reaches it.
    return ServiceProcess([sys.executable, "tests/support/echo_service.py", "--name", "aux", *extra], stack_env(base),
                          "echo")


@pytest.fixture
def mesh():
    base = free_port_base()
    proc = _echo(base)
    with client(base) as c:
        wait_until(lambda: "aux" in c.alive_services(), 15, "the echo service's liveliness token")
        yield base, proc, c
    proc.stop()


def _policies(pid: int) -> set[tuple[int, int]]:
    out = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            out.add((os.sched_getscheduler(int(task.name)), os.sched_getparam(int(task.name)).sched_priority))
        except (ProcessLookupError, PermissionError):
            pass  # a thread that just ended
    return out


def encode_truncated(i: int) -> bytes:
    from schemas import encode

    raw = encode(_imu(i))
    return raw[: len(raw) - 7]


def test_typed_messages_cross_two_processes(mesh):
    _, _, c = mesh
    got = Collector()
    c.subscribe(ECHO, got)
    pub = c.publisher(keys.IMU)
    time.sleep(0.3)
    for i in range(50):
        pub.put(_imu(i))
        time.sleep(0.002)
    wait_until(lambda: len(got) >= 50, 10, "50 echoed samples")
    items = got.snapshot()
    assert all(isinstance(m, ImuSample) for m in items)
    assert [m.t_us for m in items[:50]] == [1000 * i for i in range(50)]
    assert items[49].gyro_rad_s[0] == pytest.approx(0.49)
    # The echo republishes with its own sequence numbers: consecutive, so nothing was lost.
    assert [m.seq for m in items[:50]] == list(range(1, 51))


def test_a_direct_callback_at_real_time_priority_echoes_in_order_and_every_thread_is_fifo():
    """The loop's services: callbacks on Zenoh's own thread, the process at SCHED_FIFO (every
    thread, Zenoh's included, inherits it), its CPU in its health. Without the privilege the
    service says so and runs at normal priority."""
    base = free_port_base()
    proc = _echo(base, "--direct", "--rt-priority", "5")
    with client(base) as c:
        wait_until(lambda: "aux" in c.alive_services(), 15, "the echo service's liveliness token")
        got, health = Collector(), Collector()
        c.subscribe(ECHO, got)
        c.subscribe(keys.SERVICE_STATUS, health, key=keys.health_key("1", "aux"))
        pub = c.publisher(keys.IMU)
        time.sleep(0.3)
        for i in range(200):
            pub.put(_imu(i))
            time.sleep(0.002)
        wait_until(lambda: len(got) >= 200, 10, "200 echoed samples")
        assert [m.t_us for m in got.snapshot()[:200]] == [1000 * i for i in range(200)]
        wait_until(lambda: health.snapshot() and "cpu_s" in health.snapshot()[-1].counters, 5, "cpu_s in the health")
        assert 0 < health.snapshot()[-1].counters["cpu_s"] < 60
        policies = _policies(proc.proc.pid)
    proc.stop()
    if os.geteuid() == 0:
        assert policies == {(os.SCHED_FIFO, 5)}, policies
    else:
        assert "real-time priority 5 refused" in proc.output()
        assert {p for p, _ in policies} == {os.SCHED_OTHER}


def test_a_bad_real_time_priority_is_a_clear_error():
    with pytest.raises(ConfigError, match=r"within 0\.\.99"):
        build_config("estimator", env={"FLIGHTSTACK_RT_PRIORITY": "120"})
    with pytest.raises(ConfigError, match="not an integer"):
        build_config("estimator", env={"FLIGHTSTACK_RT_PRIORITY": "high"})
    assert build_config("estimator", env={}).rt_priority == 0


def test_bad_payload_is_counted_while_good_ones_still_flow(mesh):
    _, proc, c = mesh
    got = Collector()
    health = Collector()
    c.subscribe(ECHO, got)
    c.subscribe(keys.SERVICE_STATUS, health, key=keys.health_key("1", "aux"))
    pub = c.publisher(keys.IMU)
    time.sleep(0.3)
    imu_key = keys.IMU.key("1")
    for i in range(10):
        pub.put(_imu(i))
        c.session.put(imu_key, b"\x01\x02garbage")          # not msgpack of an ImuSample
        c.session.put(imu_key, encode_truncated(i))          # truncated
    wait_until(lambda: len(got) >= 10, 10, "the good samples")

    def counted() -> ServiceStatus | None:
        for h in reversed(health.snapshot()):
            if h.rejected.get(imu_key, 0) >= 20:
                return h
        return None

    status = wait_until(counted, 10, "20 rejections in the echo's health message")
    assert status.service == "aux" and status.state == "running"
    assert proc.alive()
    assert "rejected payload on uav/1/sensors/imu" in proc.output()


def test_liveliness_disappears_within_2_s_of_sigkill(mesh):
    _, proc, c = mesh
    changes: list[tuple[float, str, bool]] = []
    c.watch_liveliness(lambda name, alive: changes.append((time.monotonic(), name, alive)))
    wait_until(lambda: any(n == "aux" and a for _, n, a in changes), 5, "the token in the watch")
    t_kill = time.monotonic()
    proc.signal(signal.SIGKILL)
    wait_until(lambda: any(n == "aux" and not a for _, n, a in changes), 5, "the token to go")
    gone_at = next(t for t, n, a in changes if n == "aux" and not a)
    assert gone_at - t_kill < 2.0
    assert "aux" not in c.alive_services()


def test_sigterm_is_a_clean_exit_0(mesh):
    _, proc, c = mesh
    rc = proc.stop()
    assert rc == 0
    out = proc.output()
    assert "stopped (SIGTERM)" in out
    assert "Traceback" not in out
    wait_until(lambda: "aux" not in c.alive_services(), 5, "the token to go after SIGTERM")


def test_sigint_is_a_clean_exit_0(mesh):
    _, proc, _ = mesh
    proc.signal(signal.SIGINT)
    proc.proc.wait(10)
    assert proc.proc.returncode == 0
    assert "stopped (SIGINT)" in proc.output()


def test_client_mode_through_a_python_router_by_config_alone():
    base = free_port_base()
    router_ep = f"tcp/127.0.0.1:{base + 7}"
    router = ServiceProcess([sys.executable, "-m", "services.cli", "router", "--listen", router_ep],
                            stack_env(base), "router")
    client_env = {"FLIGHTSTACK_ZENOH_MODE": "client", "FLIGHTSTACK_ZENOH_CONNECT": router_ep,
                  "FLIGHTSTACK_ZENOH_LISTEN": "none"}
    echo = ServiceProcess([sys.executable, "tests/support/echo_service.py", "--name", "aux"],
                          stack_env(base, **client_env), "echo")
    try:
        from services.runtime import Service, build_config

        conf = build_config("tester", env=stack_env(base, FLIGHTSTACK_LOG_LEVEL="WARNING", **client_env))
        assert conf.zenoh["mode"] == "client"
        with Service("tester", conf, install_signal_handlers=False) as c:
            wait_until(lambda: "aux" in c.alive_services(), 20, "the echo service through the router")
            got = Collector()
            c.subscribe(ECHO, got)
            pub = c.publisher(keys.IMU)
            time.sleep(0.3)
            for i in range(20):
                pub.put(_imu(i))
            wait_until(lambda: len(got) >= 20, 10, "echoes through the router")
    finally:
        codes = (echo.stop(), router.stop())  # stop both before asserting: nothing left running
    assert codes == (0, 0)


def test_a_child_whose_launcher_is_already_gone_stops_at_once_and_a_tied_one_with_it():
    import subprocess
    import textwrap

    from services.runtime import lifeline

    # started "by" a pid that is not its parent: the launcher died before the child asked
    code = "from services.runtime import lifeline; lifeline.hold_to_parent(); import time; time.sleep(30)"
    env = {**stack_env(free_port_base()), lifeline.PARENT_ENV: "1"}
    child = subprocess.run([sys.executable, "-c", code], env=env, timeout=20)
    assert child.returncode == -signal.SIGTERM
    # a program not ours (PX4), tied through setpriv: SIGTERM when the process that started it dies
    script = textwrap.dedent("""
        import subprocess, sys, time
        from services.runtime import lifeline
        p = subprocess.Popen(lifeline.tied_argv(["sleep", "30"]))
        print(p.pid, flush=True)
        time.sleep(30)
    """)
    middle = subprocess.Popen([sys.executable, "-c", script], env=stack_env(free_port_base()),
                              stdout=subprocess.PIPE, text=True)
    grandchild = int(middle.stdout.readline())
    middle.kill()
    middle.wait(5)
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and os.path.exists(f"/proc/{grandchild}"):
        try:
            with open(f"/proc/{grandchild}/stat") as f:
                if f.read().split()[2] == "Z":
                    break
        except OSError:
            break
        time.sleep(0.05)
    else:
        assert not os.path.exists(f"/proc/{grandchild}"), "the tied program outlived its starter"


FROZEN_PEER = """
import json, sys, time, zenoh
conf = {"mode": "peer", "scouting": {"multicast": {"enabled": False}},
        "listen": {"endpoints": [sys.argv[1]]}}
with zenoh.open(zenoh.Config.from_json5(json.dumps(conf))) as session:
    session.declare_subscriber("uav/**", lambda sample: None)  # so the service sends it everything
    print("listening", flush=True)
    time.sleep(600)
"""


def test_a_peer_that_froze_does_not_hold_a_service_past_sigterm():
    """A peer that stops answering (SIGSTOP: a stalled host, a link gone dead) makes Zenoh's own
    session close wait for it (6-10 s measured); the service still stops within 5 s of SIGTERM,
    exit 0, and says what it did not wait for."""
    base = free_port_base()
    endpoint = f"tcp/127.0.0.1:{free_port_base()}"  # outside this mesh's ports
    frozen = ServiceProcess([sys.executable, "-c", FROZEN_PEER, endpoint], stack_env(base), "frozen-peer")
    echo = None
    try:
        wait_until(lambda: "listening" in frozen.output(), 10, "the peer to listen")
        echo = _echo(base, "--connect", endpoint)
        wait_until(lambda: "started" in echo.output(), 15, "the echo service up")
        frozen.signal(signal.SIGSTOP)
        with client(base) as c:  # echoed to the frozen peer until its link's buffers are full
            wait_until(lambda: "aux" in c.alive_services(), 15, "the echo service's liveliness token")
            pub = c.publisher(keys.IMU)
            for i in range(30000):
                pub.put(_imu(i))
        time.sleep(1.0)
        t0 = time.monotonic()
        rc = echo.stop(timeout_s=20)
        took_s = time.monotonic() - t0
    finally:
        frozen.signal(signal.SIGCONT)
        frozen.stop()
        if echo is not None:
            echo.stop()
    out = echo.output()
    assert rc == 0 and "stopped (SIGTERM)" in out, out[-2000:]
    assert took_s < 5.0, f"{took_s:.1f} s to stop:\n{out[-2000:]}"
    assert "Zenoh did not finish" in out, out[-2000:]  # the stall was met, and said
