"""The PX4 SITL runner (services/px4/sitl.py), the parts that need no PX4: finding an install and
its error messages, picking a free instance, the bin/ of links a build folder is started from, and
start/stop around a stand-in script (never PX4 itself).

Instances 40 and up keep these tests off real PX4 instances a developer may be running (0..9).
"""

from __future__ import annotations

import inspect
import os
import socket
import stat
import subprocess
import time
from contextlib import ExitStack
from pathlib import Path

import pytest

from services.px4 import sitl as px4_sitl
from services.px4.sitl import Px4SitlError, find_install, instance_problem, pick_instance

FAR = 40  # an instance no developer runs


SHARED_REMOTE = px4_sitl.api_port_remote(FAR)  # every instance above 9 sends its API link there


def _bind(stack: ExitStack, port: int) -> None:
    s = stack.enter_context(socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
    try:
        s.bind(("127.0.0.1", port))
    except OSError:
        pytest.skip(f"UDP port {port} is in use on this machine")


def _need_free(*instances: int) -> None:
    for i in instances:
        if why := instance_problem(i):
            pytest.skip(f"PX4 SITL instance {i} is not free here: {why}")


def _executable(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    path.chmod(path.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
    return path


def fake_build(root: Path, px4_script: str = "#!/bin/sh\necho px4 \"$0\"\n") -> Path:
    """A PX4 SITL build folder as far as the runner can tell: bin/px4 and etc/init.d-posix/rcS."""
    _executable(root / "bin" / "px4", px4_script)
    rcs = root / "etc" / "init.d-posix" / "rcS"
    rcs.parent.mkdir(parents=True)
    rcs.write_text("# PX4 startup script\n")
    return root


STAND_IN = """#!/bin/sh
echo "args: $*" > "{record}"
env | grep '^PX4_' | sort >> "{record}"
echo "INFO  [init] {ready}"
exec sleep 60
"""


def test_nothing_given_is_none():
    assert find_install(None, env={}) is None
    assert find_install("", env={px4_sitl.ENV_VAR: ""}) is None


@pytest.mark.parametrize("origin", ["flag", "env"])
def test_a_missing_path_says_so_and_where_it_came_from(tmp_path, origin):
    missing = tmp_path / "no" / "px4"
    with pytest.raises(Px4SitlError) as e:
        if origin == "flag":
            find_install(str(missing), env={})
        else:
            find_install(None, env={px4_sitl.ENV_VAR: str(missing)})
    name = "--px4-sitl" if origin == "flag" else px4_sitl.ENV_VAR
    assert str(e.value) == f"{name}={missing}: no such file or folder"


@pytest.mark.parametrize("layout", ["empty", "no_rcS", "no_bin_px4", "checkout_without_build"])
def test_a_folder_that_is_no_px4_sitl_build_is_refused(tmp_path, layout):
    d = tmp_path / "px4"
    d.mkdir()
    if layout == "no_rcS":
        _executable(d / "bin" / "px4", "#!/bin/sh\n")
    elif layout == "no_bin_px4":
        (d / "etc" / "init.d-posix").mkdir(parents=True)
        (d / "etc" / "init.d-posix" / "rcS").write_text("")
    elif layout == "checkout_without_build":
        (d / "build" / "px4_sitl_default" / "bin").mkdir(parents=True)  # configured, never built
    with pytest.raises(Px4SitlError) as e:
        find_install(str(d), env={})
    assert str(e.value) == (f"--px4-sitl={d}: not a PX4 SITL build folder (no bin/px4 and etc/init.d-posix/rcS; "
                            "build one with `make px4_sitl` in PX4-Autopilot)")


def test_a_file_that_is_not_executable_is_refused(tmp_path):
    f = tmp_path / "px4-sitl"
    f.write_text("#!/bin/sh\n")
    f.chmod(0o644)
    with pytest.raises(Px4SitlError) as e:
        find_install(None, env={px4_sitl.ENV_VAR: str(f)})
    assert str(e.value) == (f"{px4_sitl.ENV_VAR}={f}: not executable (expected a px4-sitl launcher or a build "
                            "folder)")


def test_a_build_folder_a_checkout_holding_one_and_a_launcher_are_found(tmp_path):
    build = fake_build(tmp_path / "build_copy")
    got = find_install(str(build), env={})
    assert got.kind == "build" and got.path == build.resolve()
    checkout = tmp_path / "PX4-Autopilot"
    fake_build(checkout / "build" / "px4_sitl_default")
    got = find_install(None, env={px4_sitl.ENV_VAR: str(checkout)})
    assert got.kind == "build" and got.path == (checkout / "build" / "px4_sitl_default").resolve()
    launcher = _executable(tmp_path / "px4-sitl", "#!/bin/sh\n")
    got = find_install(str(launcher), env={px4_sitl.ENV_VAR: str(build)})  # the flag wins over the environment
    assert got.kind == "launcher" and got.path == launcher.resolve()
    assert "px4-sitl launcher" in str(got)


def test_the_ports_of_an_instance():
    assert px4_sitl.bound_ports(3) == [14583, 18573, 14283, 13033, 19453, 14543]
    # above 9 every instance sends its API link to 14549 (px4-rc.mavlink)
    assert px4_sitl.api_port_remote(9) == 14549 and px4_sitl.api_port_remote(FAR) == 14549
    assert px4_sitl.bound_ports(FAR)[:5] == [14620, 18610, 14320, 13070, 19490]


def test_a_bound_port_makes_an_instance_unusable_and_the_next_one_is_picked(tmp_path):
    _need_free(FAR, FAR + 1)
    own = [p for p in px4_sitl.bound_ports(FAR) if p != SHARED_REMOTE]
    with ExitStack() as stack:
        for port in own:
            _bind(stack, port)
        assert instance_problem(FAR) == f"UDP ports {', '.join(map(str, own))} already bound"
        assert instance_problem(FAR + 1) == ""
        assert pick_instance(first=FAR, last=FAR + 1, base=tmp_path) == FAR + 1
    with ExitStack() as stack:  # one port is enough
        _bind(stack, px4_sitl.gcs_port_px4(FAR))
        assert instance_problem(FAR) == f"UDP port {px4_sitl.gcs_port_px4(FAR)} already bound"
        assert pick_instance(first=FAR, last=FAR + 1, base=tmp_path) == FAR + 1
    assert pick_instance(first=FAR, last=FAR + 1, base=tmp_path) == FAR  # all free again


def test_the_shared_remote_port_makes_every_instance_above_9_unusable(tmp_path):
    _need_free(FAR, FAR + 1)
    with ExitStack() as stack:
        _bind(stack, SHARED_REMOTE)  # a bridge listening for one of them already
        assert instance_problem(FAR + 1) == f"UDP port {SHARED_REMOTE} already bound"
        with pytest.raises(Px4SitlError) as e:
            pick_instance(first=FAR, last=FAR + 1, base=tmp_path)
    assert str(e.value) == f"no free PX4 SITL instance in {FAR}..{FAR + 1} (their UDP ports are all bound)"


def test_a_bridge_already_listening_on_the_remote_port_is_no_obstacle_when_expected():
    # a container deployment starts the bridge before PX4 (flightstack px4): 14540+N is its
    _need_free(FAR)
    with ExitStack() as stack:
        _bind(stack, px4_sitl.api_port_remote(FAR))
        assert instance_problem(FAR) == f"UDP port {px4_sitl.api_port_remote(FAR)} already bound"
        assert instance_problem(FAR, bridge_listening=True) == ""
        _bind(stack, px4_sitl.api_port_px4(FAR))  # but PX4's own ports must be free
        assert instance_problem(FAR, bridge_listening=True) == f"UDP port {px4_sitl.api_port_px4(FAR)} already bound"


def test_an_instance_another_process_is_starting_is_skipped(tmp_path):
    _need_free(FAR, FAR + 1)
    fd = px4_sitl._lock_instance(tmp_path, FAR)  # as start() holds it while PX4 runs
    assert fd is not None
    try:
        assert px4_sitl._lock_instance(tmp_path, FAR) is None
        assert pick_instance(first=FAR, last=FAR + 1, base=tmp_path) == FAR + 1
    finally:
        os.close(fd)
    assert pick_instance(first=FAR, last=FAR + 1, base=tmp_path) == FAR


def test_instance_0_is_never_picked_by_default():
    # (checked on the signature: probing instances 1..9 here would race real PX4 flights on them)
    assert inspect.signature(pick_instance).parameters["first"].default >= 1


def test_make_bin_links_every_module_to_px4_even_when_the_copy_lost_its_symlinks(tmp_path):
    build = fake_build(tmp_path / "build", "#!/bin/sh\necho \"module $(basename \"$0\") ran\"\n")
    b = build / "bin"
    for name in ("px4-commander", "px4-sih"):  # a copy that lost its symlinks: plain text files
        (b / name).write_text("px4")
    (b / "px4-param").symlink_to("px4")  # one still a symlink, as a build makes them
    _executable(b / "px4-alias.sh", "#!/bin/sh\nalias x=y\n")
    (b / "README").write_text("not a module")
    out = tmp_path / "work" / "bin"
    out.mkdir(parents=True)
    (out / "stale").write_text("from an earlier start")
    px4 = px4_sitl._make_bin(build, out)
    assert px4 == out / "px4"
    assert sorted(p.name for p in out.iterdir()) == ["px4", "px4-alias.sh", "px4-commander", "px4-param", "px4-sih"]
    assert px4.is_symlink() and px4.resolve() == (b / "px4").resolve()
    for name in ("px4-commander", "px4-param", "px4-sih"):
        link = out / name
        assert link.is_symlink() and os.readlink(link) == "px4"  # to our px4, next to it
        assert link.resolve() == (b / "px4").resolve()
    assert (out / "px4-alias.sh").resolve() == (b / "px4-alias.sh").resolve()  # kept as it is
    # the modules run (a copied plain file would fail with "Permission denied")
    r = subprocess.run([str(out / "px4-commander")], capture_output=True, text=True, timeout=10)
    assert r.returncode == 0 and r.stdout.strip() == "module px4-commander ran"


def test_start_runs_the_build_on_its_instance_and_stop_ends_it(tmp_path):
    _need_free(FAR)
    record = tmp_path / "record.txt"
    build = fake_build(tmp_path / "build", STAND_IN.format(record=record, ready=px4_sitl.READY_LINE))
    install = find_install(str(build), env={})
    base = tmp_path / "runs"
    proc = px4_sitl.start(install, FAR, base=base, wait_s=20.0, params={"SIH_LOC_H0": 12.5})
    try:
        assert proc.alive() and proc.instance == FAR and proc.system_id == FAR + 1
        assert proc.api_port == SHARED_REMOTE
        assert proc.workdir == (base / str(FAR)).resolve()
        rec = record.read_text()
        assert f"-i {FAR} -w {proc.workdir / 'rootfs'} -s etc/init.d-posix/rcS {build.resolve() / 'etc'}" in rec
        for line in ("PX4_SYS_AUTOSTART=10040", "PX4_SIM_MODEL=sihsim_quadx", "PX4_PARAM_SIH_LOC_H0=12.5"):
            assert line in rec.splitlines()
        assert px4_sitl._lock_instance(base.resolve(), FAR) is None  # held while it runs
    finally:
        proc.stop(timeout_s=5.0)
    assert not proc.alive()
    fd = px4_sitl._lock_instance(base.resolve(), FAR)
    assert fd is not None  # released
    os.close(fd)
    proc.stop()  # idempotent


def test_a_build_that_dies_during_startup_is_a_clear_error(tmp_path):
    _need_free(FAR)
    build = fake_build(tmp_path / "build", "#!/bin/sh\necho 'ERROR [init] no airframe 10040'\nexit 1\n")
    t0 = time.monotonic()
    with pytest.raises(Px4SitlError) as e:
        px4_sitl.start(find_install(str(build), env={}), FAR, base=tmp_path / "runs", wait_s=20.0)
    assert time.monotonic() - t0 < 15.0  # noticed the exit, did not wait out wait_s
    msg = str(e.value)
    assert msg.startswith(f"PX4 SITL instance {FAR} exited during startup; last lines of ")
    assert "ERROR [init] no airframe 10040" in msg
    fd = px4_sitl._lock_instance((tmp_path / "runs").resolve(), FAR)
    assert fd is not None  # the instance is free again
    os.close(fd)


def test_starting_a_taken_instance_is_refused(tmp_path):
    _need_free(FAR)
    build = fake_build(tmp_path / "build")
    with ExitStack() as stack:
        _bind(stack, px4_sitl.api_port_px4(FAR))
        with pytest.raises(Px4SitlError) as e:
            px4_sitl.start(find_install(str(build), env={}), FAR, base=tmp_path / "runs", wait_s=5.0)
    assert str(e.value) == (f"cannot start PX4 SITL instance {FAR}: UDP port {px4_sitl.api_port_px4(FAR)} already "
                            f"bound (another PX4 on instance {FAR}, or another program)")
