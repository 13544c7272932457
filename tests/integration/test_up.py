"""`flightstack up` runs what a compose file lists as local processes and stops it all."""

from __future__ import annotations

import os
import re
import signal
import sys
import time
from pathlib import Path

import pytest

from harness.processes import ROOT, ServiceProcess, client, free_port_base, stack_env, wait_until
from services.cli import up as launcher
from services.cli.main import SERVICES

DATA = ROOT / "tests" / "data"


def _up(compose: Path, base: int) -> ServiceProcess:
    return ServiceProcess([sys.executable, "-m", "services.cli", "up", "--compose", str(compose)],
                          stack_env(base), "launcher")


def test_selection_follows_profiles_skip_and_depends_on():
    doc = launcher.load_compose(DATA / "compose-echo.yaml")
    names = [s.name for s in launcher.local_services(doc, {"sim"})]
    assert names == ["first", "second"]  # router skipped locally, optional not in profile
    names = [s.name for s in launcher.local_services(doc, {"extra"})]
    assert names == ["first", "second", "optional"]
    first = launcher.local_services(doc, {"sim"})[0]
    assert first.environment == {"FLIGHTSTACK_ZENOH_MODE": None, "ECHO_MARK": "from-compose"}


def test_compose_errors_are_specific(tmp_path):
    bad = tmp_path / "c.yaml"
    bad.write_text("services:\n  a:\n    image: x\n")
    with pytest.raises(launcher.ComposeError, match="service a: no command"):
        launcher.local_services(launcher.load_compose(bad), {"sim"})
    bad.write_text("services:\n  a: {command: [x], depends_on: [b]}\n  b: {command: [y], depends_on: [a]}\n")
    with pytest.raises(launcher.ComposeError, match="cycle"):
        launcher.local_services(launcher.load_compose(bad), {"sim"})
    with pytest.raises(launcher.ComposeError, match="does not exist"):
        launcher.load_compose(tmp_path / "missing.yaml")


def test_an_unknown_profile_is_refused_with_the_known_ones(tmp_path):
    doc = launcher.load_compose(DATA / "compose-echo.yaml")
    with pytest.raises(launcher.ComposeError, match=r"unknown profile bogus: compose\.yaml has extra"):
        launcher.select(doc, ["bogus"], None)
    assert [s.name for s in launcher.select(doc, ["extra"], None)] == ["first", "second", "optional"]
    # flightstack sitl too, before anything starts (no flight folder), naming its own px4-uorb
    out = tmp_path / "flight"
    run = ServiceProcess([sys.executable, "-m", "services.cli", "sitl", "--profile", "px4-uorbb", "--output",
                          str(out)], stack_env(free_port_base()), "sitl")
    assert run.proc.wait(30) == 2
    err = run.output()
    assert "unknown profile px4-uorbb; the profiles are px4, px4-uorb, sim" in err, err
    assert not out.exists()


def test_an_unknown_stack_variable_is_refused_with_the_known_ones(tmp_path):
    known = launcher.known_env(launcher.load_compose(ROOT / "compose.yaml"))
    assert launcher.parse_env_pairs(["FLIGHTSTACK_SEED=3", "PYTHONFAULTHANDLER=1"], known) == {
        "FLIGHTSTACK_SEED": "3", "PYTHONFAULTHANDLER": "1"}  # other variables are the user's business
    with pytest.raises(launcher.ComposeError, match=r"FLIGHTSTACK_RT_PRIORTY: no part of the stack reads it "
                       r"\(did you mean FLIGHTSTACK_RT_PRIORITY\?\)"):
        launcher.parse_env_pairs(["FLIGHTSTACK_RT_PRIORTY=5"], known)
    # flightstack sitl refuses it before anything starts
    out = tmp_path / "flight"
    run = ServiceProcess([sys.executable, "-m", "services.cli", "sitl", "--env", "FLIGHTSTACK_SED=2", "--output",
                          str(out)], stack_env(free_port_base()), "sitl")
    assert run.proc.wait(30) == 2
    assert "did you mean FLIGHTSTACK_SEED?" in run.output()
    assert not out.exists()


def test_every_stack_variable_in_the_source_is_a_known_one():
    """The list --env checks against is complete: every FLIGHTSTACK_ name the code, compose.yaml
    or a service reads is in it (a new variable fails here until known_env has it)."""
    known = launcher.known_env(launcher.load_compose(ROOT / "compose.yaml"))
    names = set()
    for path in [ROOT / "compose.yaml", *sorted((ROOT / "services").rglob("*.py"))]:
        names |= set(re.findall(r"FLIGHTSTACK_[A-Z][A-Z0-9_]*[A-Z0-9]", path.read_text()))
    names |= {f"FLIGHTSTACK_{v}" for v in re.findall(r'pick\("\w+", "([A-Z_]+)"\)',
                                                     (ROOT / "services/runtime/config.py").read_text())}
    assert names - known == set()
    assert len(known) >= 20


def test_project_compose_runs_only_real_entry_points():
    doc = launcher.load_compose(ROOT / "compose.yaml")
    for profile in ("sim", "px4"):
        for svc in launcher.local_services(doc, {profile}):
            assert svc.command[0] == "flightstack"
            assert svc.command[1] in SERVICES, f"{svc.name}: {svc.command[1]} is not a flightstack service"


def test_launcher_starts_the_stack_and_stops_it_all_on_ctrl_c():
    base = free_port_base()
    up = _up(DATA / "compose-echo.yaml", base)
    with client(base) as c:
        wait_until(lambda: {"aux", "sim"} <= c.alive_services(), 20, "both echo services alive")
        up.signal(signal.SIGINT)
        up.proc.wait(20)
        assert up.proc.returncode == 0
        wait_until(lambda: not ({"aux", "sim"} & c.alive_services()), 5, "both tokens gone")
    out = up.output()
    assert "first  | " in out and "second | " in out  # prefixed lines
    assert "stack stopped: stop requested" in out
    assert "first  exit code 0" in out and "second exit code 0" in out


def test_one_failing_service_stops_the_rest_and_is_named():
    base = free_port_base()
    up = _up(DATA / "compose-failing.yaml", base)
    t0 = time.monotonic()
    up.proc.wait(30)
    out = up.output()
    assert up.proc.returncode == 3, out
    assert time.monotonic() - t0 < 25
    assert "broken exited unexpectedly with code 3" in out
    assert "broken failed (exit code 3); its last lines:" in out
    assert "broken: giving up" in out
    assert "steady exit code 0" in out  # stopped cleanly by the launcher


def test_exit_code_from_ends_the_stack_with_that_code():
    base = free_port_base()
    proc = ServiceProcess([sys.executable, "-m", "services.cli", "up", "--compose",
                           str(DATA / "compose-failing.yaml"), "--exit-code-from", "broken"],
                          stack_env(base), "launcher")
    proc.proc.wait(30)
    assert proc.proc.returncode == 3
    assert "broken finished with exit code 3" in proc.output()


def test_observer_starts_first_and_stops_last():
    base = free_port_base()
    up = _up(DATA / "compose-shutdown.yaml", base)
    with client(base) as c:
        wait_until(lambda: {"aux", "sim"} <= c.alive_services(), 20, "both services alive")
    up.signal(signal.SIGINT)
    up.proc.wait(30)
    out = up.output()
    assert up.proc.returncode == 0, out
    assert out.index("watcher | started") < out.index("worker  | started")
    worker_stopped = out.index("sim: stopped (SIGTERM)")
    watcher_stopped = out.index("aux: stopped (SIGTERM)")
    assert worker_stopped < watcher_stopped


def test_a_service_that_does_not_stop_cleanly_fails_the_run():
    base = free_port_base()
    up = ServiceProcess([sys.executable, "-m", "services.cli", "up", "--compose", str(DATA / "compose-shutdown.yaml"),
                         "--profile", "sloppy", "--only", "sloppy"], stack_env(base), "launcher")
    wait_until(lambda: "sloppy ready" in up.output(), 20, "the sloppy service")
    up.signal(signal.SIGINT)
    up.proc.wait(30)
    assert up.proc.returncode == 1
    assert "not stopped cleanly: sloppy (4)" in up.output()


def test_unrunnable_command_is_reported_and_nothing_is_left_running(tmp_path):
    bad = tmp_path / "c.yaml"
    bad.write_text("services:\n  ok: {command: [python, tests/support/echo_service.py, --name, aux]}\n"
                   "  missing: {command: [/nonexistent/binary]}\n")
    base = free_port_base()
    up = ServiceProcess([sys.executable, "-m", "services.cli", "up", "--compose", str(bad)], stack_env(base),
                        "launcher")
    up.proc.wait(30)
    out = up.output()
    assert up.proc.returncode == 1
    assert "service missing: cannot run '/nonexistent/binary'" in out
    with client(base) as c:
        time.sleep(1.0)
        assert "aux" not in c.alive_services()


def _started_pids(out: str) -> dict[str, int]:
    return {m.group(1): int(m.group(2)) for m in re.finditer(r"^(\w+)\s+\| started \(pid (\d+)\)", out, re.M)}


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] == "Z"
    except OSError:
        return True


def test_a_killed_launcher_leaves_no_service_running():
    """SIGKILL gives the launcher no chance to stop anyone: each child asked the kernel for SIGTERM
    when its launcher dies (services/runtime/lifeline.py), so each stops by itself, cleanly."""
    base = free_port_base()
    up = _up(DATA / "compose-echo.yaml", base)
    with client(base) as c:
        wait_until(lambda: {"aux", "sim"} <= c.alive_services(), 20, "both echo services alive")
        pids = _started_pids(up.output())
        assert set(pids) == {"first", "second"}, up.output()
        up.kill()
        t0 = time.monotonic()
        wait_until(lambda: all(_gone(p) for p in pids.values()), 5, "every service gone within 5 s of the SIGKILL")
        assert time.monotonic() - t0 < 5
        wait_until(lambda: not ({"aux", "sim"} & c.alive_services()), 5, "both tokens gone")


@pytest.mark.parametrize("sig", [signal.SIGHUP, signal.SIGTERM])
def test_sighup_and_sigterm_stop_the_stack_like_ctrl_c(sig):
    base = free_port_base()
    up = _up(DATA / "compose-echo.yaml", base)
    with client(base) as c:
        wait_until(lambda: {"aux", "sim"} <= c.alive_services(), 20, "both echo services alive")
        pids = _started_pids(up.output())
        up.signal(sig)
        up.proc.wait(10)
        assert up.proc.returncode == 0, up.output()
        assert all(_gone(p) for p in pids.values())


def test_a_stack_already_on_the_mesh_ports_is_named_before_anything_starts(tmp_path):
    import socket

    base = free_port_base()
    with socket.socket() as squatter:  # a stale stack's bridge, say
        squatter.bind(("127.0.0.1", base + 2))
        squatter.listen()
        for cmd in (["up"], ["sitl", "--output", str(tmp_path / "flight")]):
            t0 = time.monotonic()
            run = ServiceProcess([sys.executable, "-m", "services.cli", *cmd], stack_env(base), cmd[0])
            run.proc.wait(60)
            out = run.output()
            assert run.proc.returncode == 2, out
            assert f"TCP {base + 2} (px4_bridge's mesh port) is held by pid {os.getpid()}" in out, out
            assert "another stack runs on this machine" in out and "started (pid" not in out, out
            assert time.monotonic() - t0 < 30


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_a_signal_while_px4_boots_stops_it_and_flightstack_sitl_within_5_s(tmp_path, sig):
    """Between flights there is no flight to land: the signal unwinds the boot and PX4 is stopped."""
    from tests.support.px4 import free_instances

    build = tmp_path / "px4"
    (build / "bin").mkdir(parents=True)
    (build / "etc" / "init.d-posix").mkdir(parents=True)
    (build / "etc" / "init.d-posix" / "rcS").write_text("# not PX4\n")
    px4 = build / "bin" / "px4"
    px4.write_text(f"#!/bin/sh\necho $$ > {tmp_path}/px4.pid\nexec sleep 60\n")  # boots for ever
    px4.chmod(0o755)
    (instance,) = free_instances(1)
    base = free_port_base()
    run = ServiceProcess([sys.executable, "-m", "services.cli", "sitl", "--px4-sitl", str(build), "--instance",
                          str(instance), "--output", str(tmp_path / "flight"), "--port-base", str(base)],
                         stack_env(base), "sitl")
    wait_until(lambda: (tmp_path / "px4.pid").exists(), 30, "PX4 booting")
    pid = int((tmp_path / "px4.pid").read_text())
    run.signal(sig)
    t0 = time.monotonic()
    run.proc.wait(5)
    assert run.proc.returncode == 130, run.output()
    assert "interrupted" in run.output() and "Traceback" not in run.output(), run.output()
    wait_until(lambda: _gone(pid), 5 - (time.monotonic() - t0) + 0.5, "PX4 stopped with it")
