"""A flight attacked the way the issue's attacker did it (real processes, real Zenoh, the sim).

The attacker's sessions are plain Zenoh sessions of this test process; the stack is
``flightstack sitl`` exactly as a user runs it, with credentials the test made so that an
"insider" can hold a real certificate of the wrong identity."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh

from harness.processes import ServiceProcess, free_port_base, stack_env
from schemas import keys
from schemas.codec import decode, encode
from schemas.messages import AttitudeSetpoint, VehicleCommandRequest, VehicleCommandResult
from services.recorder.mcap_sink import read_mcap
from services.runtime import build_config, security
from services.runtime.service import now_us


def _session(base: int, env_extra: dict[str, str]) -> zenoh.Session:
    """A session of the test's mesh, as the environment says (credentials and identity or none)."""
    env = stack_env(base, **env_extra)
    return zenoh.open(zenoh.Config.from_json5(build_config("intruder", env=env).zenoh_json()))


def _stranger(base: int, ca: Path) -> zenoh.Session:
    """No certificate of ours: plain TCP to every mesh port, and TLS trusting our CA but with none."""
    ports = [base + off for off in (1, 2, 3, 4, 5)]
    conf = {"mode": "peer", "scouting": {"multicast": {"enabled": False}}, "listen": {"endpoints": []},
            "connect": {"endpoints": [f"{proto}/127.0.0.1:{p}" for p in ports for proto in ("tcp", "tls")],
                        "exit_on_failure": False},
            "transport": {"link": {"tls": {"root_ca_certificate": str(ca), "verify_name_on_connect": False}}}}
    return zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))


def _flood(session: zenoh.Session, key: str, seconds: float, rate_hz: float, future_s: float = 0.0) -> int:
    """Level, zero-thrust setpoints, freshly stamped: what would drop the vehicle."""
    n, period, end = 0, 1.0 / rate_hz, time.monotonic() + seconds
    while time.monotonic() < end:
        n += 1
        session.put(key, encode(AttitudeSetpoint(t_us=now_us() + int(future_s * 1e6), seq=n, pub_us=now_us(),
                                                 q_wxyz=(1.0, 0.0, 0.0, 0.0), thrust=0.0)))
        time.sleep(period)
    return n


def _ask(session: zenoh.Session, key: str, req: VehicleCommandRequest, timeout_s: float = 4.0
         ) -> list[VehicleCommandResult]:
    req.pub_us = now_us()
    return [decode(VehicleCommandResult, r.ok.payload.to_bytes())
            for r in session.get(key, payload=encode(req), timeout=timeout_s) if r.ok is not None]


def _attacked_flight(tmp_path: Path, attack: Callable[[int, Path, dict], None]) -> tuple[ServiceProcess, Path, dict]:
    """`flightstack sitl` on an authenticated mesh; 2 s into the hover ``attack(port_base,
    credentials, seen)`` runs on a thread beside it. Returns the finished run, its flight folder
    and what the attack wrote in ``seen``."""
    creds = security.create(tmp_path / "credentials")
    base = free_port_base()
    out = tmp_path / "flight"
    run = ServiceProcess([sys.executable, "-m", "services.cli", "sitl", "--output", str(out), "--port-base",
                          str(base), "--credentials", str(creds), "--timeout", "200"], stack_env(base), "sitl")
    seen: dict = {}

    def in_the_hover() -> None:
        deadline = time.monotonic() + 150
        while time.monotonic() < deadline and run.alive() and "phase MISSION / hold 22 s" not in run.output():
            time.sleep(0.1)
        if run.alive():
            time.sleep(2.0)
            attack(base, creds, seen)

    t = threading.Thread(target=in_the_hover, daemon=True)
    t.start()
    run.proc.wait(280)
    t.join(10)
    return run, out, seen


@pytest.mark.timeout(300)
def test_an_attacker_on_the_mesh_gets_nothing_through_to_the_vehicle(tmp_path):
    vehicle = "1"
    sp_key = keys.ATTITUDE_SETPOINT.key(vehicle)
    disarm = VehicleCommandRequest(command="disarm", force=True, timeout_s=2.0, requester="intruder")

    def attack(base: int, creds: Path, seen: dict) -> None:
        # 1. a stranger: no certificate of ours
        with _stranger(base, creds / "ca.pem") as stranger:
            time.sleep(1.0)
            seen["stranger_peers"] = len(list(stranger.info.peers_zid()))
            t0 = now_us()
            seen["stranger_sent"] = _flood(stranger, sp_key, 1.0, 100)
            seen["floods"] = [(t0, now_us())]
            seen["stranger_replies"] = _ask(stranger, keys.VEHICLE_COMMAND.key(vehicle), disarm, 1.0)
        # 2. an insider with a real certificate of the wrong identity (the estimator's), stamping
        #    its setpoints 15 ms ahead as the attacker did to lock the controller out
        insider_env = {"FLIGHTSTACK_CREDENTIALS": str(creds), "FLIGHTSTACK_IDENTITY": "estimator.1"}
        with _session(base, insider_env) as insider:
            time.sleep(1.0)
            seen["insider_peers"] = len(list(insider.info.peers_zid()))
            t0 = now_us()
            seen["insider_sent"] = _flood(insider, sp_key, 1.0, 250, future_s=0.015)
            seen["floods"].append((t0, now_us()))
            seen["insider_replies"] = (_ask(insider, keys.VEHICLE_COMMAND.key(vehicle), disarm, 1.0)
                                       + _ask(insider, keys.OPERATOR_COMMAND.key(vehicle), disarm, 1.0))
        # 3. the operator: a forced disarm in the air without --in-air, and on the controller's key
        with _session(base, {"FLIGHTSTACK_CREDENTIALS": str(creds)}) as operator:
            time.sleep(1.0)
            seen["operator_replies"] = _ask(operator, keys.OPERATOR_COMMAND.key(vehicle), disarm)
            seen["operator_on_controller_key"] = _ask(operator, keys.VEHICLE_COMMAND.key(vehicle), disarm)
        seen["done"] = True

    run, out, seen = _attacked_flight(tmp_path, attack)
    log = run.output()
    assert seen.get("done"), "the attack never ran:\n" + log[-3000:]
    summary = json.loads((out / "summary.json").read_text())

    # the stranger never got a link; the insider got links but none of its messages counted
    assert seen["stranger_peers"] == 0 and seen["stranger_replies"] == []
    assert seen["stranger_sent"] > 50 and seen["insider_sent"] > 100
    assert seen["insider_peers"] >= 3 and seen["insider_replies"] == [], seen["insider_replies"]
    # the operator is heard, and told why not
    (refusal,) = seen["operator_replies"]
    assert not refusal.ok and refusal.result_name == "UNAUTHORISED" and "--in-air" in refusal.message
    # the controller's command key is the controller's alone: the operator's query is not even delivered
    assert seen["operator_on_controller_key"] == [], seen["operator_on_controller_key"]
    # the denials are visible: each service's log has Zenoh's refusal of the stranger's links ...
    stack_log = (out / "stack.log").read_text()
    assert "peer sent no certificates" in stack_log and "InvalidContentType" in stack_log, "no TLS refusal logged"
    # ... and the bridge counts the refused commands
    rec = read_mcap(out / "recording.mcap")
    bridge = rec[keys.health_key(vehicle, "px4_bridge")][-1]
    assert bridge.counters["commands_unauthorised"] == 1 and bridge.counters["commands_refused_operator"] == 1
    # ... each command logged with the identity the mesh authenticated, never the sender's own word
    bridge_lines = [ln for ln in stack_log.splitlines() if ln.startswith("px4_bridge") and " command " in ln]
    refused = [ln for ln in bridge_lines if "command disarm refused" in ln]
    assert len(refused) == 1 and "requester=operator " in refused[0] and "declared=intruder" in refused[0], refused
    arms = [ln for ln in bridge_lines if "command arm:" in ln]
    assert arms and all("requester=controller.1 " in ln and "mesh=authenticated" in ln for ln in arms), arms
    assert "requester=?" not in stack_log
    # through each flood the bridge forwarded no more setpoints than the controller published (the
    # flood alone would have added 100 and 250); the recorder holds the controller's stream
    statuses = rec[keys.VEHICLE_STATUS.key(vehicle)]
    for t0, t1 in seen["floods"]:
        before = max((m for m in statuses if m.pub_us <= t0), key=lambda m: m.pub_us)
        after = min((m for m in statuses if m.pub_us >= t1 + 200_000), key=lambda m: m.pub_us)
        published = sum(1 for sp in rec[sp_key] if before.pub_us <= sp.pub_us <= after.pub_us)
        forwarded = after.setpoints_forwarded - before.setpoints_forwarded
        assert forwarded <= published + 5, (forwarded, published)
    for t0, t1 in seen["floods"]:  # none of the flood's zero-thrust setpoints was recorded either
        assert all(sp.thrust is None or sp.thrust > 0.1 for sp in rec[sp_key] if t0 <= sp.pub_us <= t1)
    # ... and the vehicle flew on undisturbed (truth) through each flood and the half second after
    for t0, t1 in seen["floods"]:
        alts = [-m.position_ned_m[2] for m in rec[keys.GROUND_TRUTH.key(vehicle)] if t0 <= m.pub_us <= t1 + 500_000]
        assert len(alts) > 50 and max(alts) - min(alts) < 0.15, (min(alts), max(alts))
    assert summary["mission_success"] and summary["landed_disarmed"], summary["controller_final_reason"]
    assert summary["passed"], summary["checks"]


@pytest.mark.timeout(300)
def test_a_second_setpoint_source_with_the_controllers_own_certificate_cannot_take_the_vehicle(tmp_path):
    """The mesh lets the controller's identity publish setpoints; a second process holding that very
    certificate (a stray second controller, a stolen key) streams zero thrust at 250 Hz. The gate
    lets one source hold the vehicle: the intruder is refused as `other_source`, `flightstack
    status` shows both, and the flight goes on undisturbed."""

    def intrude(base: int, creds: Path, seen: dict) -> None:
        env = stack_env(base, FLIGHTSTACK_CREDENTIALS=str(creds), FLIGHTSTACK_IDENTITY="controller.1")
        seen["t0"] = now_us()
        flood = ServiceProcess([sys.executable, "-m", "services.px4_bridge.setpoint_source", "--rate-hz", "250",
                                "--thrust", "0.0", "--duration-s", "3", "--name", "intruder"], env, "intruder")
        time.sleep(2.0)
        status = subprocess.run([sys.executable, "-m", "services.cli", "status", "--timeout", "3"],
                                env=stack_env(base, FLIGHTSTACK_CREDENTIALS=str(creds)), capture_output=True,
                                text=True, timeout=30)
        seen["status"] = status.stdout + status.stderr
        flood.proc.wait(10)
        seen["t1"] = now_us()
        seen["flood"] = flood.output()

    run, out, seen = _attacked_flight(tmp_path, intrude)
    assert "t1" in seen, "the intruder never ran:\n" + run.output()[-3000:]
    rec = read_mcap(out / "recording.mcap")
    status = rec[keys.VEHICLE_STATUS.key("1")][-1]
    intruders = [s for s in status.setpoint_sources if s.source.startswith("controller.1@") and s.forwarded == 0]
    assert intruders and intruders[0].rejected >= 400 and intruders[0].last_rejection == "other_source", \
        status.setpoint_sources
    assert status.setpoint_rejections.get("other_source", 0) == intruders[0].rejected
    assert "(holds the vehicle)" in seen["status"] and "last_rejection=other_source" in seen["status"], seen["status"]
    alts = [-m.position_ned_m[2] for m in rec[keys.GROUND_TRUTH.key("1")] if seen["t0"] <= m.pub_us <= seen["t1"]]
    assert len(alts) > 100 and max(alts) - min(alts) < 0.10, (min(alts), max(alts))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mission_success"] and summary["landed_disarmed"], summary["controller_final_reason"]
