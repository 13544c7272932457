"""compose.yaml is what the launcher runs and what Docker Compose runs, checked without an engine
(tests/flight/test_compose.py flies it on a real one)."""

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
    assert set(STACK) | {"zenoh", "report"} <= set(DOC["services"])
    # The router is `flightstack router` in the stack's image: the services' own eclipse-zenoh,
    # with mutual TLS and the access-control policy from the mounted credentials.
    router = DOC["services"]["zenoh"]
    assert router["image"] == DOC["services"]["px4_bridge"]["image"]
    cmd = router["command"]
    assert cmd[:2] == ["flightstack", "router"] and cmd[cmd.index("--credentials") + 1] == "/credentials"
    assert router["volumes"] == ["${FLIGHTSTACK_CREDENTIALS_DIR:-./credentials}/router:/credentials:ro"]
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
        if mode == "none":  # the report reads files only
            assert "networks" not in spec, name
        elif mode:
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
        # its own identity's folder alone (this vehicle's service): never another's key, never ca.key
        mounts = [v for v in spec["volumes"] if v.endswith(":/credentials:ro")]
        ident = name if name == "zenoh" else f"{name}.${{FLIGHTSTACK_VEHICLE:-1}}"
        assert mounts == [f"${{FLIGHTSTACK_CREDENTIALS_DIR:-./credentials}}/{ident}:/credentials:ro"], name
        assert env["FLIGHTSTACK_VEHICLE"] == "${FLIGHTSTACK_VEHICLE:-1}", name
        local = spec["x-local"]["environment"]
        assert local["FLIGHTSTACK_ZENOH_MODE"] is None  # removed locally: default peer mesh
    # locally the credentials are the caller's (or none): never the container's path
    services = launcher.select(DOC, None, None)
    monkeypatch.delenv("FLIGHTSTACK_CREDENTIALS", raising=False)
    assert {launcher.Launcher(services, {})._env_for(s)["FLIGHTSTACK_CREDENTIALS"] for s in services} == {""}
    monkeypatch.setenv("FLIGHTSTACK_CREDENTIALS", "/etc/fs/creds")
    assert {launcher.Launcher(services, {})._env_for(s)["FLIGHTSTACK_CREDENTIALS"] for s in services} == {
        "/etc/fs/creds"}
    # the vehicle the identities name comes from the caller's environment, as Compose takes it
    monkeypatch.setenv("FLIGHTSTACK_VEHICLE", "2")
    assert {launcher.Launcher(services, {})._env_for(s)["FLIGHTSTACK_VEHICLE"] for s in services} == {"2"}


def test_compose_runs_the_sim_by_default_and_the_px4_file_puts_real_px4_in_its_place():
    assert "profiles" not in DOC["services"]["sim"]  # docker compose up flies the sim
    assert DOC["services"]["sim"]["x-local"]["profiles"] == ["sim"]  # locally: --profile px4 leaves it out
    sim = [s.name for s in launcher.local_services(DOC, {"sim"})]
    px4 = [s.name for s in launcher.local_services(DOC, {"px4"})]
    assert "sim" in sim and "sim" not in px4 and set(sim) - {"sim"} == set(px4)
    over = yaml.safe_load((ROOT / "compose.px4.yaml").read_text())
    assert set(over["services"]) == {"sim"}
    cmd = over["services"]["sim"]["command"]
    assert cmd[:2] == ["flightstack", "px4"] and cmd[cmd.index("--px4-sitl") + 1] == "/px4"
    # the user's own build, read-only; unset, Compose stops with this message before anything runs
    (mount,) = over["services"]["sim"]["volumes"]
    assert mount.startswith("${FLIGHTSTACK_PX4_SITL:?set FLIGHTSTACK_PX4_SITL") and mount.endswith(":/px4:ro")
    proc = subprocess.run([sys.executable, "-m", "services.cli", "px4", "--help"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and all(f in proc.stdout for f in cmd[2:] if f.startswith("--"))
    assert (ROOT / "docker/px4-sitl/Dockerfile").is_file()  # a PX4 SITL build from source


def test_the_file_is_in_the_subset_both_composes_run():
    # Debian's docker-compose 1.29 refuses a top-level name; profiles, x- extensions and
    # interpolation defaults are in both
    assert set(DOC) - {"services", "networks", "volumes"} == {k for k in DOC if k.startswith("x-")}
    for name, spec in DOC["services"].items():
        assert "secrets" not in spec and "develop" not in spec, name
        build = spec.get("build") or {}
        assert set(build) <= {"context", "args", "dockerfile"}, name


def test_containers_run_as_the_images_user_unless_told_and_the_report_reads_the_flights():
    uid = re.search(r"useradd .*--uid (\d+)", (ROOT / "Dockerfile").read_text()).group(1)
    for name, spec in DOC["services"].items():
        assert spec["user"] == f"${{FLIGHTSTACK_UID:-{uid}}}:${{FLIGHTSTACK_GID:-{uid}}}", name
    report = DOC["services"]["report"]
    assert report["profiles"] == ["tools"] and report["x-local"]["skip"]  # only `docker compose run report`
    assert report["command"][:2] == ["flightstack", "report"]
    flights = "${FLIGHTSTACK_FLIGHTS_DIR:-./flights}:/app/flights"
    assert flights in report["volumes"] and flights in DOC["services"]["recorder"]["volumes"]


def test_dockerfile_builds_non_root_from_a_given_base_and_the_local_wheelhouse_only():
    text = (ROOT / "Dockerfile").read_text()
    assert re.search(r"^ARG BASE_IMAGE=python:3\.11-slim-bookworm$", text, re.M)
    assert re.search(r"^FROM \$\{BASE_IMAGE\}$", text, re.M)
    assert re.search(r"^USER (?!root)\S+", text, re.M)
    # every pip install is from the wheelhouse, never an index
    installs = re.findall(r"pip install[^\n&]*", text)
    assert installs and all("--no-index" in i for i in installs), installs
    # the dependency layer comes before the code, so it stays cached while the code changes
    assert text.index("COPY docker/wheels/") < text.index("COPY services")
    assert DOC["services"]["px4_bridge"]["build"]["args"]["BASE_IMAGE"] == (
        "${FLIGHTSTACK_BASE_IMAGE:-python:3.11-slim-bookworm}")


def test_dockerignore_sends_only_what_the_image_needs():
    lines = [ln.strip() for ln in (ROOT / ".dockerignore").read_text().splitlines()
             if ln.strip() and not ln.startswith("#")]
    assert lines[0] == "*"  # everything out, then only these back in
    allowed = {ln[1:].rstrip("/") for ln in lines if ln.startswith("!")}
    assert allowed == {"pyproject.toml", "README.md", "schemas", "services", "harness", "docker/wheels"}
    assert "**/__pycache__" in lines
