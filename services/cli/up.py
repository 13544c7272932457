"""``flightstack up``: run the stack described by ``compose.yaml`` as local processes.

``compose.yaml`` is the single description of the stack: Docker Compose reads it in a
container deployment, and this launcher reads the same services, commands and environment to
run them as plain processes on one machine (no Docker, no router). Per service, an optional
``x-local`` block says what differs locally:

    x-local:
      skip: true                 # not run locally (e.g. the Zenoh router container)
      profiles: [sim]            # the profiles that run it locally (Compose's own: ``profiles``)
      observer: true             # starts first and stops last (the recorder sees everything)
      environment: {KEY: value}  # overrides; a null value removes the variable
      command: [...]             # replaces the command (avoid: it leaves Docker's untested)

Commands starting with ``flightstack`` run as ``<this python> -m services.cli ...`` and
``python`` as this interpreter, so a local run never depends on PATH.
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import os
import re
import selectors
import shlex
import signal
import subprocess
import sys
import threading
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import yaml

from services.runtime import lifeline

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_COMPOSE = ROOT / "compose.yaml"
COLORS = ["36", "33", "35", "32", "34", "31", "96", "93"]


class ComposeError(ValueError):
    """compose.yaml cannot be run locally; the message names the service and the field."""


@dataclass
class LocalService:
    name: str
    command: list[str]
    environment: dict[str, str | None]
    depends_on: list[str] = field(default_factory=list)
    profiles: list[str] = field(default_factory=list)
    observer: bool = False  # starts first, stops last (the recorder)


def _as_env(name: str, raw: Any) -> dict[str, str | None]:
    if raw is None:
        return {}
    if isinstance(raw, list):
        out: dict[str, str | None] = {}
        for item in raw:
            k, sep, v = str(item).partition("=")
            out[k] = v if sep else None
        return out
    if isinstance(raw, dict):
        return {str(k): (None if v is None else str(v)) for k, v in raw.items()}
    raise ComposeError(f"service {name}: environment must be a mapping or a list")


def _as_command(name: str, raw: Any) -> list[str]:
    if isinstance(raw, str):
        return raw.split()
    if isinstance(raw, list) and raw and all(isinstance(a, str | int | float) for a in raw):
        return [str(a) for a in raw]
    raise ComposeError(f"service {name}: command must be a non-empty list of strings")


def load_compose(path: Path = DEFAULT_COMPOSE) -> dict[str, Any]:
    try:
        doc = yaml.safe_load(Path(path).read_text())
    except FileNotFoundError:
        raise ComposeError(f"{path} does not exist") from None
    except yaml.YAMLError as exc:
        raise ComposeError(f"{path} is not valid YAML: {exc}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("services"), dict):
        raise ComposeError(f"{path} has no 'services' mapping")
    return doc


_VAR = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)(?::?-([^}]*))?\}")


def _interpolate(value: str, env: dict[str, str]) -> str:
    """Compose-style ${VAR} and ${VAR:-default}."""
    return _VAR.sub(lambda m: env.get(m.group(1)) or (m.group(2) or ""), value)


def local_services(doc: dict[str, Any], profiles: set[str]) -> list[LocalService]:
    """The services to run locally for ``profiles``, in dependency order."""
    chosen: dict[str, LocalService] = {}
    for name, spec in doc["services"].items():
        spec = spec or {}
        local = spec.get("x-local") or {}
        if local.get("skip"):
            continue
        svc_profiles = list(local.get("profiles", spec.get("profiles")) or [])
        if svc_profiles and not profiles.intersection(svc_profiles):
            continue
        raw_cmd = local.get("command", spec.get("command"))
        if raw_cmd is None:
            raise ComposeError(f"service {name}: no command (an image's default cannot run locally)")
        env = _as_env(name, spec.get("environment"))
        env.update(_as_env(name, local.get("environment")))
        deps = spec.get("depends_on") or []
        deps = list(deps.keys()) if isinstance(deps, dict) else list(deps)
        chosen[name] = LocalService(name, _as_command(name, raw_cmd), env, deps, svc_profiles,
                                    observer=bool(local.get("observer")))
    ordered: list[LocalService] = []
    seen: set[str] = set()

    def visit(n: str, stack: tuple[str, ...]) -> None:
        if n in seen or n not in chosen:
            return
        if n in stack:
            raise ComposeError(f"depends_on cycle: {' -> '.join((*stack, n))}")
        for d in chosen[n].depends_on:
            visit(d, (*stack, n))
        seen.add(n)
        ordered.append(chosen[n])

    for n in chosen:
        visit(n, ())
    return ordered


def resolve_argv(command: list[str]) -> list[str]:
    head, rest = command[0], command[1:]
    if head == "flightstack":
        return [sys.executable, "-m", "services.cli", *rest]
    if head in ("python", "python3"):
        return [sys.executable, *rest]
    return command


class Launcher:
    """Starts services as child processes, prefixes their output, stops them all together.

    Services start in dependency order and stop in reverse, one at a time. Observers
    (``x-local: {observer: true}``, the recorder) start first and stop last, so they see
    everything the others publish, including their last messages."""

    def __init__(
        self,
        services: list[LocalService],
        env_overrides: dict[str, str] | None = None,
        out: IO[str] | None = None,
        exit_code_from: str | None = None,
        color: bool | None = None,
    ) -> None:
        self.services = sorted(services, key=lambda s: not s.observer)  # stable: observers first
        self.env_overrides = env_overrides or {}
        self.out = out or sys.stdout
        self.exit_code_from = exit_code_from
        self.color = self.out.isatty() if color is None else color
        self.procs: dict[str, subprocess.Popen] = {}
        self.tails: dict[str, deque[str]] = {}
        self.stop_codes: dict[str, int] = {}
        self._width = max((len(s.name) for s in services), default=8)
        self._out_lock = threading.Lock()
        self._pump: threading.Thread | None = None
        self._sel = selectors.DefaultSelector()
        self._partial: dict[str, bytes] = {}
        self.failed: tuple[str, int] | None = None
        self.stop_reason = ""

    def _emit(self, name: str, line: str) -> None:
        idx = [s.name for s in self.services].index(name) if name in self.procs else 0
        prefix = f"{name:<{self._width}} | "
        if self.color:
            prefix = f"\x1b[{COLORS[idx % len(COLORS)]}m{prefix}\x1b[0m"
        with self._out_lock:
            self.out.write(prefix + line.rstrip("\n") + "\n")
            self.out.flush()

    def _env_for(self, svc: LocalService) -> dict[str, str]:
        # compose's environment, then x-local's (None removes), then the caller's overrides;
        # ${VAR} in compose values sees the overrides too
        env = {**os.environ, **self.env_overrides}
        for k, v in svc.environment.items():
            if v is None:
                env.pop(k, None)
            else:
                env[k] = _interpolate(v, env)
        env.update(self.env_overrides)
        env = lifeline.child_env(env)  # it stops when this launcher dies, even by SIGKILL
        env["PYTHONUNBUFFERED"] = "1"
        env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
        return env

    def start(self) -> None:
        """Start every service; if one cannot be started, stop those already running and raise."""
        for svc in self.services:
            env = self._env_for(svc)
            argv = [_interpolate(a, env) for a in resolve_argv(svc.command)]
            try:
                proc = subprocess.Popen(
                    argv, env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                    stdin=subprocess.DEVNULL, start_new_session=True,
                )
            except OSError as exc:
                self.stop_reason = f"{svc.name} could not be started: {exc}"
                self.stop()
                raise ComposeError(f"service {svc.name}: cannot run {argv[0]!r}: {exc}") from None
            self.procs[svc.name] = proc
            self.tails[svc.name] = deque(maxlen=30)
            os.set_blocking(proc.stdout.fileno(), False)
            self._sel.register(proc.stdout, selectors.EVENT_READ, svc.name)
            self._emit(svc.name, f"started (pid {proc.pid}): {' '.join(svc.command)}")
        self._pump = threading.Thread(target=self._pump_output, name="launcher-output", daemon=True)
        self._pump.start()

    def _pump_output(self) -> None:
        # Raw reads split into lines here: a partial line never blocks the other services' output.
        while self._sel.get_map():
            for key, _ in self._sel.select(timeout=0.2):
                name = key.data
                try:
                    chunk = os.read(key.fileobj.fileno(), 65536)
                except BlockingIOError:
                    continue
                if not chunk:
                    self._sel.unregister(key.fileobj)
                    rest = self._partial.pop(name, b"")
                    if rest:
                        self._line(name, rest)
                    continue
                data = self._partial.pop(name, b"") + chunk
                *lines, tail = data.split(b"\n")
                if tail:
                    self._partial[name] = tail
                for raw in lines:
                    self._line(name, raw)

    def _line(self, name: str, raw: bytes) -> None:
        line = raw.decode(errors="replace").rstrip("\r")
        self.tails[name].append(line)
        self._emit(name, line)

    def poll(self) -> tuple[str, int] | None:
        """The first service that has exited, with its code."""
        for name, proc in self.procs.items():
            rc = proc.poll()
            if rc is not None:
                return name, rc
        return None

    def wait(self, stop_event: threading.Event) -> int:
        """Run until Ctrl-C/SIGTERM (stop_event) or a service exits; then stop all.

        Returns the ``exit_code_from`` service's code when it is the one that ended the run, the
        failed service's code when one exited unexpectedly, else 0 only if every service stopped
        cleanly (exit 0 after SIGTERM)."""
        code = 0
        while not stop_event.wait(0.1):
            exited = self.poll()
            if exited is None:
                continue
            name, rc = exited
            if name == self.exit_code_from:
                self.stop_reason = f"{name} finished with exit code {rc}"
                code = rc
            else:
                self.failed = (name, rc)
                self.stop_reason = f"{name} exited unexpectedly with code {rc}"
                code = rc or 1
            break
        else:
            self.stop_reason = self.stop_reason or "stop requested"
        codes = self.stop()
        unclean = {n: c for n, c in codes.items() if c != 0 and (n, c) != self.failed and n != self.exit_code_from}
        if unclean and code == 0:
            self.stop_reason += "; not stopped cleanly: " + ", ".join(f"{n} ({c})" for n, c in unclean.items())
            code = 1
        return code

    def stop(self, timeout_s: float = 10.0) -> dict[str, int]:
        """Stop one service at a time in reverse start order (dependents before what they depend
        on, as Docker Compose does), observers last: the controller gets to land the vehicle
        through a bridge and autopilot that are still running. SIGTERM, then SIGKILL after
        ``timeout_s``."""
        observers = {s.name for s in self.services if s.observer}
        order = [n for n in reversed(list(self.procs)) if n not in observers]
        order += [n for n in self.procs if n in observers]
        for name in order:
            proc = self.procs[name]
            self._signal(name, signal.SIGTERM)
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self._emit(name, f"did not stop within {timeout_s:.0f} s of SIGTERM: killing")
                self._signal(name, signal.SIGKILL)
                proc.wait(5)
            self.stop_codes[name] = proc.returncode
        if self._pump is not None:
            self._pump.join(timeout=3)
        return dict(self.stop_codes)

    def _signal(self, name: str, sig: int) -> None:
        proc = self.procs[name]
        if proc.poll() is None:
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                pass

    def report(self) -> str:
        lines = [f"stack stopped: {self.stop_reason}"]
        for name, proc in self.procs.items():
            lines.append(f"  {name:<{self._width}} exit code {proc.returncode}")
        if self.failed:
            name, rc = self.failed
            lines.append(f"{name} failed (exit code {rc}); its last lines:")
            lines.extend(f"  {ln}" for ln in list(self.tails[name])[-15:])
        return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="flightstack up",
        description="Start the services listed in compose.yaml as local processes (no Docker). "
        "Their output is prefixed with the service name; Ctrl-C or one service failing stops all.",
    )
    p.add_argument("--compose", type=Path, default=DEFAULT_COMPOSE, help="compose file (default: compose.yaml)")
    p.add_argument("--profile", action="append", default=None,
                   help="compose profile(s) to enable (default: sim)")
    p.add_argument("--only", action="append", default=None, help="run only these services (repeatable)")
    p.add_argument("--exit-code-from", help="stop the stack when this service exits and return its code")
    p.add_argument("--env", action="append", default=[], metavar="KEY=VALUE",
                   help="extra environment for every service (repeatable)")
    p.add_argument("--service-args", action="append", default=[], metavar="SERVICE=ARGS",
                   help="extra command-line arguments for one service, e.g. 'sim=--imu-hz 1000' (repeatable; "
                        "appended, so they win over compose.yaml's)")
    p.add_argument("--list", action="store_true", help="print the services and commands, run nothing")
    return p


def apply_service_args(services: list[LocalService], pairs: list[str]) -> list[LocalService]:
    """``--service-args NAME=ARGS`` (shell-quoted ARGS) appended to service NAME's command."""
    for pair in pairs:
        name, sep, extra = pair.partition("=")
        if not sep or not name:
            raise ComposeError(f"--service-args {pair!r} is not SERVICE=ARGS")
        services = with_extra_args(services, name, shlex.split(extra))
    return services


def known_env(doc: dict[str, Any]) -> set[str]:
    """Every FLIGHTSTACK_ variable the stack reads: the runtime's, and those compose.yaml
    interpolates (``${FLIGHTSTACK_SEED:-1}``), and the PX4 SITL locator."""
    from services.px4.sitl import ENV_VAR as PX4_SITL_VAR
    from services.runtime.config import ENV_PREFIX, RUNTIME_ENV

    found: set[str] = set()

    def walk(node: Any) -> None:
        if isinstance(node, str):
            found.update(m.group(1) for m in _VAR.finditer(node))
        elif isinstance(node, dict):
            for k, v in node.items():
                walk(k)
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)

    walk(doc)
    # PARENT_ENV: set by every launcher for its children (its own pid wins over any --env)
    return ({ENV_PREFIX + v for v in RUNTIME_ENV} | {PX4_SITL_VAR, lifeline.PARENT_ENV}
            | {v for v in found if v.startswith(ENV_PREFIX)})


def parse_env_pairs(pairs: list[str], known: set[str] | None = None) -> dict[str, str]:
    """``--env KEY=VALUE`` pairs. With ``known``: a FLIGHTSTACK_ key not among them is refused (a
    typo would otherwise be ignored by every service and the flight fly without it)."""
    from services.runtime.config import ENV_PREFIX

    env = {}
    for pair in pairs:
        k, sep, v = pair.partition("=")
        if not sep or not k:
            raise ComposeError(f"--env {pair!r} is not KEY=VALUE")
        if known is not None and k.startswith(ENV_PREFIX) and k not in known:
            close = difflib.get_close_matches(k, known, n=1)
            raise ComposeError(f"--env {k}: no part of the stack reads it"
                               + (f" (did you mean {close[0]}?)" if close else "")
                               + f"; the stack's variables are {', '.join(sorted(known))}")
        env[k] = v
    return env


def profiles_of(doc: dict[str, Any]) -> set[str]:
    """Every profile a local run may select: a service's ``profiles`` (or its ``x-local`` ones),
    and the top-level ``x-local-profiles`` (a profile that only leaves services out)."""
    found = set(doc.get("x-local-profiles") or [])
    for spec in doc["services"].values():
        spec = spec or {}
        local = spec.get("x-local") or {}
        if not local.get("skip"):
            found.update(local.get("profiles", spec.get("profiles")) or [])
    return found


def select(doc: dict[str, Any], profiles: list[str] | None, only: list[str] | None) -> list[LocalService]:
    unknown = set(profiles or []) - profiles_of(doc)
    if unknown:  # never fall back to another flight silently
        raise ComposeError(f"unknown profile {', '.join(sorted(unknown))}: compose.yaml has "
                           f"{', '.join(sorted(profiles_of(doc)))}")
    services = local_services(doc, set(profiles or ["sim"]))
    if only:
        unknown = set(only) - {s.name for s in services}
        if unknown:
            raise ComposeError(f"--only names services not in the selected profiles: {', '.join(sorted(unknown))}")
        services = [s for s in services if s.name in only]
    if not services:
        raise ComposeError("no service to run (check --profile and --only)")
    return services


def with_extra_args(services: list[LocalService], name: str, extra: list[str]) -> list[LocalService]:
    """A copy of ``services`` where service ``name``'s command has ``extra`` appended."""
    if name not in {s.name for s in services}:
        raise ComposeError(f"no service {name!r} among {', '.join(s.name for s in services)}")
    return [dataclasses.replace(s, command=[*s.command, *extra]) if s.name == name else s for s in services]


def check_credentials(services: list[LocalService], env: dict[str, str]) -> None:
    """With FLIGHTSTACK_CREDENTIALS set, every service's files exist and are readable: one line
    naming the file before anything starts, not a stack of failing services."""
    from services.runtime import security

    folder = env.get("FLIGHTSTACK_CREDENTIALS")
    if not folder:
        return
    vehicle = env.get("FLIGHTSTACK_VEHICLE") or "1"
    for svc in services:
        try:
            security.identity_files(Path(folder), security.identity_for(svc.name, vehicle))
        except security.CredentialsError as exc:
            raise ComposeError(f"service {svc.name}: {exc}") from None


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        services = apply_service_args(select(load_compose(args.compose), args.profile, args.only), args.service_args)
        env = parse_env_pairs(args.env, known_env(load_compose(args.compose)))
    except ComposeError as exc:
        print(f"flightstack up: {exc}", file=sys.stderr)
        return 2
    try:
        check_credentials(services, {**os.environ, **env})
    except ComposeError as exc:
        print(f"flightstack up: {exc}", file=sys.stderr)
        return 2
    if not args.list and not {**os.environ, **env}.get("FLIGHTSTACK_ZENOH_LISTEN"):
        from services.runtime import ports

        base_raw = {**os.environ, **env}.get("FLIGHTSTACK_ZENOH_PORT_BASE")
        conflict = ports.mesh_conflict(int(base_raw) if base_raw and base_raw.isdigit() else None,
                                       [s.name for s in services])
        if conflict:
            print(f"flightstack up: {conflict}", file=sys.stderr)
            return 2
    if args.list:
        for s in sorted(services, key=lambda s: not s.observer):  # start order
            print(f"{s.name:<12} {' '.join(s.command)}")
        return 0
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):  # a closed terminal stops it too
        signal.signal(sig, lambda *_: stop.set())
    launcher = Launcher(services, env, exit_code_from=args.exit_code_from)
    try:
        launcher.start()
    except ComposeError as exc:
        print(f"flightstack up: {exc}", file=sys.stderr)
        return 1
    code = launcher.wait(stop)
    print(launcher.report(), file=sys.stderr)
    return code


if __name__ == "__main__":
    sys.exit(main())
