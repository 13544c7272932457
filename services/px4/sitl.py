"""Real PX4 SITL (SIH) started and stopped by the project: found by a flag or an environment
variable, never by a path of ours.

``FLIGHTSTACK_PX4_SITL`` (or ``--px4-sitl PATH``) names either

- a PX4 SITL build folder: ``bin/px4`` and ``etc/init.d-posix/rcS`` (``build/px4_sitl_default``
  of PX4-Autopilot after ``make px4_sitl``, or a PX4-Autopilot checkout holding that build), from
  which we start ``bin/px4`` ourselves; or
- a launcher with the ``start -i N`` / ``stop -i N`` interface that prints ``PX4_PID=`` and
  ``PX4_LOG=`` (a ``px4-sitl`` script).

PX4 SITL instance ``N`` is MAVLink system ``N + 1`` and binds, all on 127.0.0.1
(ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink): the API link 14580+N (sending to 14540+N,
where the bridge listens; 14549 for every N above 9), the GCS link 18570+N (-> 14550), and three
more links 14280+N, 13030+N and 19450+N. An instance is free when none of those ports (nor the
API link's remote port) is bound; instances 1..9 have remote ports of their own.

A build folder is started in a fresh working directory per instance (parameters, dataman, logs:
``<base>/<N>/rootfs``) with a ``bin/`` of its own: PX4's startup script calls its modules as
``px4-<module>`` commands found next to the binary, which a build makes as symlinks; a copy of a
build that lost its symlinks (plain files holding "px4") would fail with "Permission denied" on
every one, so we always make those links ourselves.
"""

from __future__ import annotations

import fcntl
import os
import shutil
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

from services.runtime import lifeline, ports

ENV_VAR = "FLIGHTSTACK_PX4_SITL"
AIRFRAME_SIH_QUADX = 10040
READY_LINE = "Startup script returned successfully"

# PX4 parameters of the SITL boots of a flight (flightstack sitl, flightstack px4; build folders: a
# launcher boots PX4 stock).
# SENS_BAR_AUTOCAL 0: PX4 moves its barometer onto the GNSS altitude once, some seconds after boot
# (SIH: 0.5-0.7 m). A vehicle in the field flies minutes after boot; a SITL flight arms ~4 s after
# it, so that step landed in the take-off in 2 of 4 uORB flights here (PX4 uptime 5.2 s, 0.6 s
# after take-off) and held the height 6 cm off for the flight. The estimator's handling of a
# recalibration in flight is exercised by its tests and by bench/replay_estimator.py --baro-reset.
FLIGHT_PARAMS = {"SENS_BAR_AUTOCAL": 0}


class Px4SitlError(RuntimeError):
    """PX4 SITL cannot be found, started or stopped; the message says what and why."""


# PX4 SITL's MAVLink ports (ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink): the one place the
# bridge, the sim, the tools and the tests take them from
API_PX4_PORT_BASE = 14580  # PX4 instance N binds its API (onboard) link at this + N ...
API_REMOTE_PORT_BASE = 14540  # ... and sends it to this + N, for N <= 9
API_REMOTE_SHARED_PORT = 14549  # every instance above 9 sends here
GCS_PX4_PORT_BASE = 18570  # its GCS link (which sends to 14550)
OTHER_PX4_PORT_BASES = (14280, 13030, 19450)  # three more links every instance binds


# The vehicle's physics in PX4 SIH's parameters (src/modules/simulation/simulator_sih/sih_params.c),
# under the project's sim's names (services/sim/params.py SimParams), so one ``--airframe`` flies
# the same vehicle in both. SIH's defaults are the sim's.
SIH_AIRFRAME_PARAMS = {
    "mass_kg": "SIH_MASS",
    "max_thrust_n": "SIH_T_MAX",
    "max_yaw_torque_nm": "SIH_Q_MAX",
    "motor_tau_s": "SIH_T_TAU",
    "drag_n_per_m_s": "SIH_KDV",
    "angular_damping_nm_per_rad_s": "SIH_KDW",
    "ixx_kg_m2": "SIH_IXX",
    "iyy_kg_m2": "SIH_IYY",
    "izz_kg_m2": "SIH_IZZ",
    "arm_roll_m": "SIH_L_ROLL",
    "arm_pitch_m": "SIH_L_PITCH",
}


def set_param(proc: Px4Process, name: str, value: float) -> None:
    """Set one PX4 parameter on a running instance, live (PX4's ``param set``; a launcher's
    ``param -i N NAME VALUE``). Raises Px4SitlError with PX4's answer when it fails."""
    if proc.install.kind == "launcher":
        cmd = [str(proc.install.path), "param", "-i", str(proc.instance), name, f"{value:g}"]
        cwd = None
    else:
        cmd = [str(proc.workdir / "bin" / "px4-param"), "--instance", str(proc.instance), "set", name, f"{value:g}"]
        cwd = proc.workdir / "rootfs"
    try:
        r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise Px4SitlError(f"PX4 SITL instance {proc.instance}: param set {name} {value:g}: {exc}") from None
    if r.returncode != 0:
        raise Px4SitlError(f"PX4 SITL instance {proc.instance}: param set {name} {value:g} failed "
                           f"({r.returncode}): {(r.stdout + r.stderr).strip()[-300:]}")


def api_port_px4(instance: int) -> int:
    """The UDP port PX4 binds for its API (onboard) link."""
    return API_PX4_PORT_BASE + instance


def api_port_remote(instance: int) -> int:
    """Where PX4 sends its API link (the bridge's ``udpin`` port): 14540+N, but every instance
    above 9 sends to 14549, so at most one of those can fly at a time."""
    return API_REMOTE_PORT_BASE + instance if instance <= 9 else API_REMOTE_SHARED_PORT


def gcs_port_px4(instance: int) -> int:
    return GCS_PX4_PORT_BASE + instance


def bound_ports(instance: int) -> list[int]:
    """Every UDP port PX4 instance ``instance`` binds, plus the API link's remote port."""
    return [api_port_px4(instance), gcs_port_px4(instance), *(b + instance for b in OTHER_PX4_PORT_BASES),
            api_port_remote(instance)]


def udp_port_taken(port: int, host: str = "127.0.0.1") -> bool:
    return ports.taken(port, udp=True, host=host)


def px4_running(instance: int) -> bool:
    """Something (a PX4, most likely) holds instance ``instance``'s API port."""
    return udp_port_taken(api_port_px4(instance))


@dataclass(frozen=True)
class Px4Install:
    kind: str  # "build" (we start bin/px4) or "launcher" (start/stop script)
    path: Path  # the build folder, or the launcher

    def __str__(self) -> str:
        return f"{self.path} ({'PX4 SITL build' if self.kind == 'build' else 'px4-sitl launcher'})"


def _is_build(p: Path) -> bool:
    return (p / "bin" / "px4").is_file() and (p / "etc" / "init.d-posix" / "rcS").is_file()


def find_install(value: str | os.PathLike | None = None, env: dict[str, str] | None = None) -> Px4Install | None:
    """The PX4 SITL named by ``value`` (a flag) or else ``$FLIGHTSTACK_PX4_SITL``; None when neither
    is set. Raises Px4SitlError when the path given is not a PX4 SITL."""
    env = os.environ if env is None else env
    origin = "--px4-sitl"
    if value is None or str(value) == "":
        value = env.get(ENV_VAR, "")
        origin = ENV_VAR
        if not value:
            return None
    p = Path(value).expanduser()
    if not p.exists():
        raise Px4SitlError(f"{origin}={value}: no such file or folder")
    p = p.resolve()
    if p.is_dir():
        for cand in (p, p / "build" / "px4_sitl_default", p / "build" / "px4_sitl_zenoh"):
            if _is_build(cand):
                return Px4Install("build", cand)
        raise Px4SitlError(f"{origin}={value}: not a PX4 SITL build folder (no bin/px4 and "
                           "etc/init.d-posix/rcS; build one with `make px4_sitl` in PX4-Autopilot)")
    if not os.access(p, os.X_OK):
        raise Px4SitlError(f"{origin}={value}: not executable (expected a px4-sitl launcher or a build folder)")
    return Px4Install("launcher", p)


def default_base_dir() -> Path:
    return Path(os.environ.get("TMPDIR", "/tmp")) / f"flightstack-px4-{os.getuid()}"


@dataclass
class Px4Process:
    """One running PX4 SITL instance (ours: we stop it)."""

    install: Px4Install
    instance: int
    pid: int
    log_path: Path
    workdir: Path
    started_s: float  # time.monotonic() at start
    boot_s: float = 0.0  # start to startup script done
    _popen: subprocess.Popen | None = field(default=None, repr=False)
    _lock_fd: int | None = field(default=None, repr=False)

    @property
    def system_id(self) -> int:
        return self.instance + 1

    @property
    def api_port(self) -> int:
        return api_port_remote(self.instance)

    def alive(self) -> bool:
        if self._popen is not None:
            return self._popen.poll() is None
        try:
            os.kill(self.pid, 0)
        except OSError:
            return False
        try:  # a zombie is not alive
            return Path(f"/proc/{self.pid}/stat").read_text().split()[2] != "Z"
        except (OSError, IndexError):
            return False

    def log_tail(self, n: int = 12) -> str:
        try:
            lines = self.log_path.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join(lines[-n:])

    def stop(self, timeout_s: float = 10.0) -> None:
        """SIGTERM to PX4 (SIGKILL after ``timeout_s``); frees the instance. Idempotent."""
        try:
            if self.install.kind == "launcher":
                subprocess.run([str(self.install.path), "stop", "-i", str(self.instance), "-d",
                                str(self.workdir.parent)], capture_output=True, timeout=timeout_s + 5)
            if self.alive():
                _signal_group(self.pid, signal.SIGTERM)
                end = time.monotonic() + timeout_s
                while self.alive() and time.monotonic() < end:
                    time.sleep(0.05)
                if self.alive():
                    _signal_group(self.pid, signal.SIGKILL)
                    end = time.monotonic() + 2.0
                    while self.alive() and time.monotonic() < end:
                        time.sleep(0.05)
            if self._popen is not None:
                try:
                    self._popen.wait(timeout=1.0)
                except subprocess.TimeoutExpired:
                    pass
        finally:
            if self._lock_fd is not None:
                os.close(self._lock_fd)
                self._lock_fd = None

    def __enter__(self) -> Px4Process:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def _signal_group(pid: int, sig: int) -> None:
    try:
        os.killpg(pid, sig)  # PX4 runs in a session of its own: its whole group
    except OSError:
        try:
            os.kill(pid, sig)
        except OSError:
            pass


def _lock_instance(base: Path, instance: int) -> int | None:
    """An exclusive lock on ``<base>/<instance>.lock`` (None when another process holds it)."""
    base.mkdir(parents=True, exist_ok=True)
    fd = os.open(base / f"{instance}.lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


def instance_problem(instance: int, bridge_listening: bool = False) -> str:
    """Why instance ``instance`` cannot be started now ('' when it can). ``bridge_listening``: the
    API link's remote port is the bridge's, already waiting for PX4 (a container deployment)."""
    ports = bound_ports(instance)
    if bridge_listening:
        ports.remove(api_port_remote(instance))
    taken = [p for p in ports if udp_port_taken(p)]
    if taken:
        return f"UDP port{'s' if len(taken) > 1 else ''} {', '.join(map(str, taken))} already bound"
    return ""


def pick_instance(first: int = 1, last: int = 9, base: Path | None = None) -> int:
    """The first instance >= ``first`` whose ports are free and that nobody else is starting.
    Instance 0 is never picked by default: a user's own PX4 lives there."""
    if not 0 <= first <= last:
        raise Px4SitlError(f"no PX4 SITL instance to pick in {first}..{last} (first must be >= 0 and <= last)")
    base = base or default_base_dir()
    for i in range(first, last + 1):
        if instance_problem(i):
            continue
        fd = _lock_instance(base, i)
        if fd is None:
            continue
        os.close(fd)
        return i
    raise Px4SitlError(f"no free PX4 SITL instance in {first}..{last} (their UDP ports are all bound)")


def _make_bin(install: Path, bin_dir: Path) -> Path:
    """``bin_dir/px4`` -> the build's binary, and ``px4-<module>`` -> ``px4`` for every module
    the build has (its ``bin/px4-*`` entries, symlinks or not); ``px4-alias.sh`` as it is."""
    if bin_dir.exists():
        shutil.rmtree(bin_dir)
    bin_dir.mkdir(parents=True)
    (bin_dir / "px4").symlink_to(install / "bin" / "px4")
    for entry in sorted((install / "bin").iterdir()):
        name = entry.name
        if not name.startswith("px4-"):
            continue
        if name.endswith(".sh"):
            (bin_dir / name).symlink_to(entry)
        else:
            (bin_dir / name).symlink_to("px4")
    return bin_dir / "px4"


def start(install: Px4Install, instance: int | None = None, *, base: Path | None = None, wait_s: float = 30.0,
          speed_factor: float = 1.0, params: dict[str, float] | None = None,
          zenoh: str | None = None, zenoh_publishers: tuple[str, ...] = (),
          bridge_listening: bool = False) -> Px4Process:
    """Boot a fresh PX4 SITL SIH quadrotor on ``instance`` (default: the first free one from 1) and
    wait until its startup script has finished. Raises Px4SitlError with PX4's last log lines when
    it cannot start. ``params``: PX4 parameters set at boot, through the environment
    (``PX4_PARAM_<NAME>``, which PX4's init.d-posix/rcS applies after the airframe's defaults);
    build folders only. ``zenoh``: also start PX4's Zenoh module (uORB topics over Zenoh), a
    zenoh-pico client of the router at that locator (``tcp/HOST:PORT``), once PX4 is up;
    ``zenoh_publishers``: uORB topics it publishes besides its defaults (build folders only).
    ``bridge_listening``: the API link's remote port may be bound already (by the bridge)."""
    base = (base or default_base_dir()).resolve()
    if instance is None:
        instance = pick_instance(base=base)
    if instance < 0:
        raise Px4SitlError(f"PX4 SITL instance must be >= 0, got {instance}")
    problem = instance_problem(instance, bridge_listening)
    if problem:
        raise Px4SitlError(f"cannot start PX4 SITL instance {instance}: {problem} "
                           f"(another PX4 on instance {instance}, or another program)")
    lock_fd = _lock_instance(base, instance)
    if lock_fd is None:
        raise Px4SitlError(f"cannot start PX4 SITL instance {instance}: another flightstack process is starting it")
    t0 = time.monotonic()
    try:
        if install.kind == "launcher":
            if zenoh_publishers:
                raise Px4SitlError("extra Zenoh publishers need a PX4 SITL build folder, not a launcher")
            proc = _start_launcher(install, instance, base, wait_s, zenoh)
        else:
            proc = _start_build(install, instance, base, wait_s, speed_factor, params or {})
            if zenoh:
                try:
                    start_zenoh(proc, zenoh, zenoh_publishers)
                except BaseException:
                    proc.stop()
                    raise
    except BaseException:
        os.close(lock_fd)
        raise
    proc._lock_fd = lock_fd
    proc.started_s = t0
    proc.boot_s = time.monotonic() - t0
    return proc


def _start_build(install: Px4Install, instance: int, base: Path, wait_s: float, speed_factor: float,
                 params: dict[str, float]) -> Px4Process:
    workdir = base / str(instance)
    if workdir.exists():
        shutil.rmtree(workdir)
    rootfs = workdir / "rootfs"
    rootfs.mkdir(parents=True)
    px4 = _make_bin(install.path, workdir / "bin")
    log_path = workdir / "px4.log"
    env = {k: v for k, v in os.environ.items() if not k.startswith("PX4_")}
    env.update(PX4_SYS_AUTOSTART=str(AIRFRAME_SIH_QUADX), PX4_SIMULATOR="sihsim", PX4_SIM_MODEL="sihsim_quadx",
               PX4_SIM_SPEED_FACTOR=f"{speed_factor:g}", HEADLESS="1")
    for name, value in params.items():
        env[f"PX4_PARAM_{name}"] = f"{value:g}"
    # tied to this process: PX4 stops when whoever started it dies (services/runtime/lifeline.py)
    cmd = lifeline.tied_argv([str(px4), "-d", "-i", str(instance), "-w", str(rootfs), "-s", "etc/init.d-posix/rcS",
                              str(install.path / "etc")])
    with open(log_path, "wb") as log:
        try:
            popen = subprocess.Popen(cmd, cwd=install.path, env=env, stdin=subprocess.DEVNULL, stdout=log,
                                     stderr=subprocess.STDOUT, start_new_session=True)
        except OSError as exc:
            raise Px4SitlError(f"cannot run {install.path / 'bin' / 'px4'}: {exc}") from None
    proc = Px4Process(install, instance, popen.pid, log_path, workdir, time.monotonic(), _popen=popen)
    try:
        _wait_ready(proc, wait_s)
    except BaseException:  # interrupted while booting: no PX4 left behind
        proc.stop()
        raise
    return proc


def start_zenoh(proc: Px4Process, locator: str, publishers: tuple[str, ...]) -> None:
    """PX4's Zenoh module (src/modules/zenoh): it reads the router's locator from
    ``zenoh/net.txt`` in its working directory (``client;<locator>``), then each extra uORB
    topic is added as a publisher on its default key (``zenoh config add publisher``, kept in
    ``zenoh/pub.csv`` beside the defaults), and the module started."""
    rootfs = proc.workdir / "rootfs"
    (rootfs / "zenoh").mkdir(exist_ok=True)
    (rootfs / "zenoh" / "net.txt").write_text(f"client;{locator}")
    zenoh_cmd = str(proc.workdir / "bin" / "px4-zenoh")
    steps = [["config", "add", "publisher", f"/fmu/out/{topic}", topic] for topic in publishers] + [["start"]]
    for step in steps:
        try:
            r = subprocess.run([zenoh_cmd, "--instance", str(proc.instance), *step], cwd=rootfs,
                               capture_output=True, text=True, timeout=20)
        except (OSError, subprocess.TimeoutExpired) as exc:
            raise Px4SitlError(f"PX4 SITL instance {proc.instance}: zenoh {' '.join(step)}: {exc}") from None
        if r.returncode != 0:
            raise Px4SitlError(f"PX4 SITL instance {proc.instance}: zenoh {' '.join(step)} failed "
                               f"({r.returncode}): {(r.stdout + r.stderr).strip()[-300:]}")


def _start_launcher(install: Px4Install, instance: int, base: Path, wait_s: float,
                    zenoh: str | None = None) -> Px4Process:
    cmd = [str(install.path), "start", "-i", str(instance), "-d", str(base), "-w", str(int(max(1, wait_s)))]
    if zenoh:
        cmd += ["-z", zenoh]
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=wait_s + 15)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise Px4SitlError(f"{install.path} start failed: {exc}") from None
    out = dict(line.split("=", 1) for line in r.stdout.splitlines() if "=" in line)
    if r.returncode != 0 or "PX4_PID" not in out:
        why = (r.stderr.strip() or r.stdout.strip() or f"exit code {r.returncode}").splitlines()[-1]
        log = out.get("PX4_LOG")
        tail = ""
        if log and Path(log).is_file():
            tail = "\n" + "\n".join(Path(log).read_text(errors="replace").splitlines()[-8:])
        if "PX4_PID" in out:
            _signal_group(int(out["PX4_PID"]), signal.SIGKILL)
        raise Px4SitlError(f"PX4 SITL instance {instance} did not start ({install.path}): {why}{tail}")
    log_path = Path(out.get("PX4_LOG", base / str(instance) / "px4.log"))
    return Px4Process(install, instance, int(out["PX4_PID"]), log_path, Path(out.get("PX4_DIR", log_path.parent)),
                      time.monotonic())


def _wait_ready(proc: Px4Process, wait_s: float) -> None:
    end = time.monotonic() + wait_s
    while True:
        try:
            text = proc.log_path.read_text(errors="replace")
        except OSError:
            text = ""
        if READY_LINE in text:
            return
        if not proc.alive():
            tail = proc.log_tail()
            proc.stop()
            raise Px4SitlError(f"PX4 SITL instance {proc.instance} exited during startup; "
                               f"last lines of {proc.log_path}:\n{tail}")
        if time.monotonic() > end:
            tail = proc.log_tail()
            proc.stop()
            raise Px4SitlError(f"PX4 SITL instance {proc.instance} did not finish its startup within {wait_s:g} s; "
                               f"last lines of {proc.log_path}:\n{tail}")
        time.sleep(0.1)
