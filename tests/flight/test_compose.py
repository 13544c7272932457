"""`docker compose up` as the README documents it, on a real Docker engine: the image built from
the local wheelhouse, credentials made for the containers' user, the sim's mission flown through
the router with mutual TLS, judged by `docker compose run --rm report` on the sim's truth; the
same on real PX4 SITL from a mounted build (compose.px4.yaml); and each bad input of a container
deployment ending in one clear line and a non-zero exit, with nothing left running after `down`.

The engine is DOCKER_HOST's (``.ci/run`` starts one when the machine has none); without an
engine that answers, or without Compose, these tests are skipped with the reason. Compose is
``docker compose`` (v2) when the client has it, else Debian's ``docker-compose`` (1.29).
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from schemas import keys
from schemas.names import SERVICES
from services.px4 import sitl as px4_sitl
from services.recorder.mcap_sink import read_mcap

ROOT = Path(__file__).resolve().parents[2]
UID = 10001  # the image's user (Dockerfile), compose.yaml's default FLIGHTSTACK_UID


def _compose_command() -> list[str] | None:
    docker = shutil.which("docker")
    if docker and subprocess.run([docker, "compose", "version"], capture_output=True).returncode == 0:
        return [docker, "compose"]
    legacy = shutil.which("docker-compose")
    return [legacy] if legacy else None


COMPOSE = _compose_command()


def _engine_problem() -> str:
    if shutil.which("docker") is None:
        return "no docker client on PATH"
    if COMPOSE is None:
        return "neither `docker compose` nor `docker-compose` is installed"
    r = subprocess.run(["docker", "info", "--format", "{{.ServerVersion}}"], capture_output=True, text=True,
                       timeout=30)
    if r.returncode != 0:
        return f"no Docker engine answers{' at ' + os.environ['DOCKER_HOST'] if 'DOCKER_HOST' in os.environ else ''}"
    return ""


pytestmark = pytest.mark.skipif(bool(_engine_problem()), reason=_engine_problem() or "engine ok")


@pytest.fixture(scope="module")
def image() -> str:
    """flightstack:latest from this checkout, as `make image` builds it (wheelhouse, base, build)."""
    r = subprocess.run(["make", "image"], cwd=ROOT, capture_output=True, text=True, timeout=1200)
    assert r.returncode == 0, f"make image failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return "flightstack:latest"


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Deployment:
    """One Compose project of the stack in a folder of its own: its credentials, flights and
    router port; ``down`` at the end, and a check that nothing of it is left."""

    def __init__(self, folder: Path, files: tuple[str, ...] = ("compose.yaml",), env: dict[str, str] | None = None):
        self.folder = folder
        self.project = f"fstest{uuid.uuid4().hex[:8]}"
        self.files = [str(ROOT / f) for f in files]
        self.env = {**os.environ, "FLIGHTSTACK_CREDENTIALS_DIR": str(folder / "credentials"),
                    "FLIGHTSTACK_FLIGHTS_DIR": str(folder / "flights"),
                    "FLIGHTSTACK_ROUTER_PORT": str(_free_tcp_port()), **(env or {})}

    def compose(self, *args: str, timeout_s: float = 600, env: dict[str, str] | None = None
                ) -> subprocess.CompletedProcess:
        cmd = [*COMPOSE, "-p", self.project, *(a for f in self.files for a in ("-f", f)), *args]
        try:
            return subprocess.run(cmd, cwd=ROOT, env={**self.env, **(env or {})}, capture_output=True, text=True,
                                  timeout=timeout_s)
        except subprocess.TimeoutExpired as exc:
            out = (exc.stdout or b"").decode(errors="replace") if isinstance(exc.stdout, bytes) else exc.stdout
            pytest.fail(f"{' '.join(cmd)} did not end within {timeout_s:.0f} s; its last output:\n"
                        f"{(out or '')[-4000:]}")

    def credentials(self, *extra: str) -> Path:
        r = subprocess.run([sys.executable, "-m", "services.cli", "credentials", str(self.folder / "credentials"),
                            *extra], cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        return self.folder / "credentials"

    def flights(self) -> Path:
        path = self.folder / "flights"
        path.mkdir()
        os.chown(path, UID, UID)
        return path

    def up(self, timeout_s: float = 600) -> subprocess.CompletedProcess:
        return self.compose("up", "--exit-code-from", "controller", timeout_s=timeout_s)

    def containers(self) -> list[str]:
        r = subprocess.run(["docker", "ps", "-a", "--filter", f"label=com.docker.compose.project={self.project}",
                            "--format", "{{.Names}} {{.Status}}"], capture_output=True, text=True, timeout=60)
        return [ln for ln in r.stdout.splitlines() if ln.strip()]

    def down(self) -> list[str]:
        self.compose("down", "--volumes", "--remove-orphans", "--timeout", "20", timeout_s=180)
        return self.containers()


@pytest.fixture
def deployment(tmp_path, image):
    made: list[Deployment] = []

    def make(**kw) -> Deployment:
        d = Deployment(tmp_path, **kw)
        made.append(d)
        return d

    yield make
    for d in made:
        left = d.down()
        assert left == [], f"docker compose down left containers of {d.project}: {left}"


def _judge(d: Deployment, up: subprocess.CompletedProcess, truth: str, every_check: bool = True) -> dict:
    """The flight's report (docker compose run --rm report) and its links, from the recording.
    ``every_check``: the report passes (exit 0); else (real PX4, whose 2 % settling of the step
    varies from flight to flight: issue 25) what this deployment must show: hover, landed, disarmed."""
    out = up.stdout + up.stderr
    assert up.returncode == 0, f"docker compose up exited {up.returncode}:\n{out[-5000:]}"
    assert "mission succeeded" in out, out[-3000:]
    report = d.compose("run", "--rm", "report", timeout_s=300)
    said = f"{report.stdout[-3000:]}\n{report.stderr[-2000:]}"
    assert report.returncode in ((0,) if every_check else (0, 1)), f"the report failed:\n{said}"
    assert "landed and disarmed   True" in report.stdout, said
    summary = json.loads((d.folder / "flights" / "latest" / "summary.json").read_text())
    assert summary["truth_source"].startswith(truth), summary["truth_source"]
    assert summary["landed_disarmed"] is True and summary["reached_offboard"] is True
    assert summary["hover_rms_m"] <= 0.05, summary["hover_rms_m"]
    assert summary["touchdown_speed_m_s"] <= 0.5, summary["touchdown_speed_m_s"]
    if report.returncode:
        print("\nchecks not met on this flight: " + ", ".join(k for k, v in summary["checks"].items() if not v))
    # every link mutual TLS: the router listens on tls/ only, every service connected to it over
    # tls/ with its own certificate, and its health (recorded) says it authenticated as itself
    assert "router: started" in out and "listen=tls/0.0.0.0:7447" in out
    health = read_mcap(d.folder / "flights" / "latest" / "recording.mcap",
                       topics={keys.health_key("1", name) for name in SERVICES})
    for name in SERVICES:
        if name == "sim" and truth.startswith("PX4"):
            continue  # the sim's place runs PX4, which speaks MAVLink only
        assert f"{name}: started" in out and "connect=tls/zenoh:7447" in out, name
        seen = {h.identity for h in health.get(keys.health_key("1", name), [])}
        assert seen == {f"{name}.1"}, f"{name} authenticated as {seen}"
    return summary


@pytest.mark.timeout(1500)
def test_docker_compose_up_flies_the_sims_mission_through_the_router_with_mutual_tls(deployment):
    d = deployment()
    d.credentials("--uid", str(UID))
    d.flights()
    up = d.up()
    summary = _judge(d, up, "sim ground truth")
    print(f"\ncompose (sim): hover {summary['hover_rms_m']:.3f} m, landed and disarmed {summary['landed_disarmed']}")
    assert d.down() == []


@pytest.mark.timeout(1500)
def test_docker_compose_flies_real_px4_from_a_mounted_build(deployment):
    install = px4_sitl.find_install()
    if install is None or install.kind != "build":
        pytest.skip(f"no PX4 SITL build folder in {px4_sitl.ENV_VAR} (bin/px4 and etc/) to mount")
    d = deployment(files=("compose.yaml", "compose.px4.yaml"), env={px4_sitl.ENV_VAR: str(install.path)})
    d.credentials("--uid", str(UID))
    d.flights()
    up = d.up()
    if up.returncode != 0 and _px4_lost_its_own_sensors(up.stdout + up.stderr):
        # seen once in ~10 container flights: PX4 SIH's barometer, magnetometer, GPS and battery
        # simulations (one work queue) all stopped right after arming while its IMU went on, so
        # neither PX4 nor we had a height: PX4's failure, not the deployment's. Flown once more.
        print("\nPX4 SIH's own sensor simulation stopped in flight (\"No valid data from Baro 0\"): flying again")
        d.compose("down", "--volumes", "--remove-orphans", "--timeout", "20", timeout_s=180)
        up = d.up()
    assert "px4: PX4 SITL instance 0 up" in up.stdout, up.stdout[-3000:]
    summary = _judge(d, up, "PX4 SIH ground truth", every_check=False)
    print(f"\ncompose (PX4): hover {summary['hover_rms_m']:.3f} m, landed and disarmed {summary['landed_disarmed']}")


def _px4_lost_its_own_sensors(out: str) -> bool:
    """PX4 said, after arming, that its (simulated) barometer gives no valid data."""
    armed = out.find("Armed by external command")
    return armed >= 0 and "Preflight Fail: No valid data from Baro 0" in out[armed:]


def _failed_clearly(r: subprocess.CompletedProcess, *needles: str, d: Deployment | None = None) -> str:
    """``up`` failed, saying ``needles``: in its own output, or (a container that exits before
    Compose attaches to it shows its lines only there) in ``docker compose logs``, as the README says."""
    out = r.stdout + r.stderr
    assert r.returncode != 0, f"exit code 0 for a deployment that cannot fly:\n{out[-3000:]}"
    if d is not None:
        logs = d.compose("logs", "--no-color", timeout_s=120)
        out += logs.stdout + logs.stderr
    for needle in needles:
        assert needle in out, f"{needle!r} not said:\n{out[-4000:]}"
    assert "Traceback" not in out, out[-4000:]
    return out


@pytest.mark.timeout(600)
def test_no_credentials_folder_is_one_line_per_service_and_exit_2(deployment):
    d = deployment()
    d.flights()
    r = d.up(timeout_s=300)
    assert r.returncode == 2, r.returncode  # the controller's: it could not join the mesh
    out = _failed_clearly(r, ": /credentials holds no ca.pem: make them with `flightstack credentials DIR`", d=d)
    assert any(ln.endswith("exited with code 2") for ln in out.splitlines() if "_1 exited" in ln), out[-2000:]


@pytest.mark.timeout(600)
def test_credentials_only_their_maker_can_read_name_the_folder_and_the_fix(deployment):
    d = deployment()
    d.credentials()  # no --uid: 0700 folders of the maker, not the containers' user
    d.flights()
    r = d.up(timeout_s=300)
    _failed_clearly(r, "credentials folder /credentials is not readable by this user",
                    "flightstack credentials DIR --uid", d=d)


@pytest.mark.timeout(600)
def test_credentials_of_another_deployment_are_told_apart_from_a_router_not_up(deployment, tmp_path):
    d = deployment()
    ours = d.credentials("--uid", str(UID))
    other = tmp_path / "other"
    r = subprocess.run([sys.executable, "-m", "services.cli", "credentials", str(other), "--uid", str(UID)],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    shutil.rmtree(ours / "router")
    shutil.copytree(other / "router", ours / "router", symlinks=True)  # the router is another deployment's
    for path in [ours / "router", *(ours / "router").iterdir()]:
        os.chown(path, UID, UID)
    d.flights()
    r = d.up(timeout_s=300)
    _failed_clearly(r, "the router at tls/zenoh:7447 presents a certificate our CA did not sign",
                    "another deployment", d=d)


@pytest.mark.timeout(600)
def test_router_port_already_taken_fails_naming_it(deployment):
    d = deployment()
    d.credentials("--uid", str(UID))
    d.flights()
    port = d.env["FLIGHTSTACK_ROUTER_PORT"]
    with socket.socket() as squatter:
        squatter.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        squatter.bind(("127.0.0.1", int(port)))
        squatter.listen()
        r = d.up(timeout_s=300)
    _failed_clearly(r, f"127.0.0.1:{port}", "address already in use")


@pytest.mark.timeout(300)
def test_engine_not_running_is_said_and_nothing_starts(tmp_path):
    d = Deployment(tmp_path, env={"DOCKER_HOST": f"unix://{tmp_path}/no-engine.sock"})
    r = d.up(timeout_s=120)
    out = r.stdout + r.stderr
    assert r.returncode != 0, out
    # Compose's own words (v2: "Cannot connect to the Docker daemon"; Debian's 1.29 prints its own
    # traceback ending in this line): none of the stack's services ran, so none of ours
    said = ("Cannot connect to the Docker daemon", "Error while fetching server API version")
    assert any(s in out for s in said), out[-2000:]
    assert "flightstack" not in out.replace(str(ROOT), "").replace(d.project, ""), out[-2000:]


@pytest.mark.timeout(600)
def test_a_service_dying_at_start_is_named_with_its_last_lines_and_a_non_zero_exit(deployment, tmp_path):
    broken = tmp_path / "compose.broken.yaml"
    broken.write_text("services:\n  estimator:\n"
                      '    command: ["flightstack", "estimator", "--model", "no-such-model"]\n')
    d = deployment(files=("compose.yaml", str(broken)))
    d.credentials("--uid", str(UID))
    d.flights()
    r = d.up(timeout_s=300)
    out = _failed_clearly(r, "no-such-model", d=d)
    assert any("estimator" in ln and "exited with code" in ln for ln in out.splitlines()), out[-3000:]
