"""compose.yaml is valid for Docker Compose and is what the launcher runs (no Docker engine here,
so the file is checked for what can be checked without one)."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest
import yaml

from services.cli import up as launcher
from services.cli.main import SERVICES

ROOT = launcher.ROOT


DOC = yaml.safe_load((ROOT / "compose.yaml").read_text())


STACK = ["px4_bridge", "sim", "estimator", "controller", "recorder"]


def test_stack_services_exist_with_our_own_authenticated_router():
    assert set(STACK) | {"zenoh", "px4-sitl"} <= set(DOC["services"])
    # The router is `flightstack router` in the stack's image: the services' own eclipse-zenoh,
    # with mutual TLS and the access-control policy from the mounted credentials.
    router = DOC["services"]["zenoh"]
    assert router["image"] == DOC["services"]["px4_bridge"]["image"]
    cmd = router["command"]
    assert cmd[:2] == ["flightstack", "router"] and cmd[cmd.index("--credentials") + 1] == "/credentials"
    assert any(v.endswith(":/credentials:ro") for v in router["volumes"])
    proc = subprocess.run([sys.executable, "-m", "services.cli", "router", "--help"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and all(f in proc.stdout for f in cmd[2:] if f.startswith("--"))


@pytest.mark.parametrize("name", STACK)
def test_each_service_runs_a_real_entry_point_with_working_help(name):
    spec = DOC["services"][name]
    cmd = spec["command"]
    assert cmd[0] == "flightstack" and cmd[1] in SERVICES
    proc = subprocess.run([sys.executable, "-m", "services.cli", cmd[1], "--help"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "usage: " in proc.stdout
    # Every flag the compose command passes is one the service knows.
    for flag in (a for a in cmd[2:] if a.startswith("--")):
        assert flag in proc.stdout, f"{name}: {flag} is not an option of flightstack {cmd[1]}"


@pytest.mark.parametrize("name", STACK)
def test_healthcheck_is_the_services_liveliness(name):
    test = DOC["services"][name]["healthcheck"]["test"]
    assert test[:4] == ["CMD", "flightstack", "status", "--wait-alive"]
    assert test[4] == name


def test_networks_and_network_modes_are_consistent():
    declared = set(DOC["networks"])
    for name, spec in DOC["services"].items():
        mode = spec.get("network_mode")
        if mode:
            assert "networks" not in spec, f"{name}: network_mode and networks exclude each other"
            target = mode.removeprefix("service:")
            assert target in DOC["services"], f"{name}: network_mode names unknown service {target}"
        else:
            assert set(spec.get("networks", [])) <= declared, name
            assert spec.get("networks"), f"{name} is on no network"


def test_depends_on_names_existing_services():
    for name, spec in DOC["services"].items():
        for dep in spec.get("depends_on", []):
            assert dep in DOC["services"], f"{name} depends on unknown {dep}"


def test_containers_use_the_router_with_credentials_and_local_runs_the_mesh(monkeypatch):
    for name in STACK:
        spec = DOC["services"][name]
        env = spec["environment"]
        assert env["FLIGHTSTACK_ZENOH_MODE"] == "client"
        assert env["FLIGHTSTACK_ZENOH_CONNECT"] == "tcp/zenoh:7447"  # made tls/ by the credentials
        assert env["FLIGHTSTACK_CREDENTIALS"] == "/credentials"
        assert any(v.endswith(":/credentials:ro") for v in spec["volumes"]), name
        local = spec["x-local"]["environment"]
        assert local["FLIGHTSTACK_ZENOH_MODE"] is None  # removed locally: default peer mesh
    # locally the credentials are the caller's (or none): never the container's path
    services = launcher.select(DOC, None, None)
    monkeypatch.delenv("FLIGHTSTACK_CREDENTIALS", raising=False)
    assert {launcher.Launcher(services, {})._env_for(s)["FLIGHTSTACK_CREDENTIALS"] for s in services} == {""}
    monkeypatch.setenv("FLIGHTSTACK_CREDENTIALS", "/etc/fs/creds")
    assert {launcher.Launcher(services, {})._env_for(s)["FLIGHTSTACK_CREDENTIALS"] for s in services} == {
        "/etc/fs/creds"}


def test_profiles_swap_sim_for_real_px4():
    sim = [s.name for s in launcher.local_services(DOC, {"sim"})]
    px4 = [s.name for s in launcher.local_services(DOC, {"px4"})]
    assert "sim" in sim and "sim" not in px4
    assert DOC["services"]["px4-sitl"]["profiles"] == ["px4"]
    assert (ROOT / "docker/px4-sitl/Dockerfile").is_file()


def test_dockerfile_is_slim_pinned_non_root_and_caches_dependencies():
    text = (ROOT / "Dockerfile").read_text()
    base = re.search(r"^FROM (\S+)", text, re.M).group(1)
    assert re.fullmatch(r"python:3\.11\.\d+-slim-\w+", base), base
    assert re.search(r"^USER (?!root)\S+", text, re.M)
    # The dependency layer is built from pyproject.toml before the code is copied.
    assert text.index("COPY pyproject.toml") < text.index("COPY services")
