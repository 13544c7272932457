"""The controller with the real sim, bridge and estimator, each its own process, over real UDP
MAVLink and Zenoh: reaching OFFBOARD, hovering and landing, and each failsafe.

Ground truth (the sim's ``sim/ground_truth`` key) is the judge: what PX4 and the vehicle did,
not what the controller says.
"""

from __future__ import annotations

import re
import signal
import time

import pytest

from harness.processes import Collector, ServiceProcess, client, free_port_base, free_udp_port, stack_env, wait_until
from schemas import keys
from schemas.messages import VehicleCommandRequest

# generous for a loaded 2-core machine; the 100 ms default is exercised by the pure tests
ESTIMATE_TIMEOUT_MS = "250"


class Stack:
    def __init__(self, *controller_args: str) -> None:
        self.base = free_port_base()
        env = stack_env(self.base)
        self.px4_port = free_udp_port()
        self.api_port = free_udp_port()
        self.procs: list[ServiceProcess] = []
        self.sim = self._start("services.sim", "--mavlink-bind-port", str(self.px4_port),
                               "--mavlink-target-port", str(self.api_port), "--mavlink-bind-host", "127.0.0.1",
                               "--boot-arming-delay-s", "2", "--seed", "4", env=env)
        self.bridge = self._start("services.px4_bridge", "--mavlink", f"udpin:127.0.0.1:{self.api_port}", env=env)
        self.estimator = self._start("services.estimator", env=env)
        self.client = client(self.base)
        self.truth = Collector()
        self.status = Collector()
        self.setpoints = Collector()
        self.controller_args = ("--estimate-timeout-ms", ESTIMATE_TIMEOUT_MS, *controller_args)
        self.controller: ServiceProcess | None = None
        self.env = env

    def _start(self, module: str, *args: str, env) -> ServiceProcess:
        p = ServiceProcess.module(module, *args, env=env)
        self.procs.append(p)
        return p

    def __enter__(self) -> Stack:
        c = self.client.__enter__()
        c.subscribe(keys.GROUND_TRUTH, self.truth)
        c.subscribe(keys.CONTROLLER_STATUS, self.status)
        c.subscribe(keys.ATTITUDE_SETPOINT, lambda m: self.setpoints((time.monotonic(), m)))
        est = Collector()
        c.subscribe(keys.ESTIMATOR_STATE, est)
        try:
            wait_until(lambda: len(est) > 50 and len(self.truth) > 10, 60, "estimates and ground truth flowing",
                       period_s=0.2)
        except AssertionError:
            self.__exit__()
            raise AssertionError(f"stack did not come up: {len(est)} estimates, {len(self.truth)} truth\n"
                                 f"{self.logs()}") from None
        self.controller = self._start("services.controller", *self.controller_args, env=self.env)
        return self

    def __exit__(self, *exc: object) -> None:
        for p in reversed(self.procs):
            p.stop()
        self.client.__exit__(None, None, None)

    def logs(self) -> str:
        return "\n".join(f"--- {p.name}\n{p.output()[-4000:]}" for p in self.procs)

    def last(self):
        items = self.truth.snapshot()
        return items[-1] if items else None

    def height(self) -> float:
        items = self.truth.snapshot()
        return items[0].position_ned_m[2] - items[-1].position_ned_m[2] if items else 0.0

    def phase(self) -> str:
        items = self.status.snapshot()
        return items[-1].phase if items else ""

    def in_flight(self, timeout_s: float = 90.0) -> None:
        wait_until(lambda: self.phase() == "MISSION" and self.height() > 1.5, timeout_s,
                   "the vehicle flying the mission", period_s=0.1)


def logged_phases(log: str) -> list[str]:
    out: list[str] = []
    for m in re.finditer(r" controller: ([A-Z_]+): .* phase=([A-Z_]+)$", log, re.M):
        if not out or out[-1] != m.group(2):
            out.append(m.group(2))
    return out


@pytest.mark.timeout(240)
def test_reaches_offboard_hovers_and_lands():
    with Stack("--takeoff-alt", "2", "--hold", "6") as s:
        ctl = s.controller
        wait_until(lambda: not ctl.alive(), 150, "the controller to finish", period_s=0.2)
        assert ctl.proc.returncode == 0, s.logs()
        truth = s.truth.snapshot()
        z0 = truth[0].position_ned_m[2]
        flying = [t for t in truth if t.armed]
        assert flying, "never armed"
        assert {t.nav_state_name for t in flying} == {"OFFBOARD"}, s.logs()  # no failsafe mode in between
        heights = [z0 - t.position_ned_m[2] for t in flying]
        assert 1.8 < max(heights) < 2.4
        # the hold: most of the armed time near 2 m
        near = [h for h in heights if abs(h - 2.0) < 0.15]
        assert len(near) > 0.3 * len(heights)
        time.sleep(1.0)
        end = s.last()
        assert end.on_ground and not end.armed
        # every transition is in the controller's log (the test's subscription may join late)
        phases = logged_phases(ctl.output())
        assert phases == ["WAIT_LINK", "WAIT_ESTIMATE", "STREAM", "REQUEST_OFFBOARD", "ARM", "MISSION", "LAND",
                          "DISARM", "DONE"], phases
        statuses = s.status.snapshot()
        assert statuses[-1].phase == "DONE" and statuses[-1].done and statuses[-1].success


@pytest.mark.timeout(240)
def test_estimator_killed_in_flight_px4_lands():
    with Stack("--takeoff-alt", "2", "--hold", "120") as s:
        s.in_flight()
        s.estimator.kill()
        t_kill = time.monotonic()
        wait_until(lambda: not s.controller.alive(), 30, "the controller to exit", period_s=0.1)
        assert s.controller.proc.returncode == 3, s.logs()
        last = s.status.snapshot()[-1]
        assert last.phase == "FAILSAFE" and "estimate stale" in last.reason and "PX4 accepted LAND" in last.reason
        # no setpoint computed after the estimate stopped (allow the in-flight ones)
        late = [t for t, _ in s.setpoints.snapshot() if t > t_kill + 0.5]
        assert late == []
        # (the controller may have watched PX4 land and disarm before it exited: AUTO_LAND seen while armed)
        wait_until(lambda: any(t.armed and t.nav_state_name == "AUTO_LAND" for t in s.truth.snapshot()), 10,
                   "PX4 in AUTO_LAND")
        wait_until(lambda: s.last().on_ground and not s.last().armed, 60, "PX4 to land and disarm", period_s=0.2)


@pytest.mark.timeout(240)
def test_vehicle_put_in_hold_controller_stops_and_does_not_reenter():
    with Stack("--takeoff-alt", "2", "--hold", "120", "--stay") as s:
        s.in_flight()
        res = s.client.query(keys.VEHICLE_COMMAND, VehicleCommandRequest(command="set_mode", mode="HOLD"), 10.0)
        assert res.ok, res
        wait_until(lambda: s.phase() == "ABORTED", 10, "the controller to give up control", period_s=0.1)
        t_abort = time.monotonic()
        assert "vehicle left OFFBOARD by itself: now AUTO_LOITER" in s.status.snapshot()[-1].reason
        time.sleep(4.0)
        late = [t for t, _ in s.setpoints.snapshot() if t > t_abort + 0.5]
        assert late == []
        end = s.last()
        assert end.armed and end.nav_state_name == "AUTO_LOITER" and not end.on_ground
        assert s.controller.alive()  # --stay: still running, still out of the way
        s.controller.signal(signal.SIGTERM)
        wait_until(lambda: not s.controller.alive(), 20, "the controller to exit")
        assert s.controller.proc.returncode == 3
        # the controller did not touch the vehicle on its way out (it had already let go)
        assert s.last().nav_state_name == "AUTO_LOITER"
        res = s.client.query(keys.VEHICLE_COMMAND, VehicleCommandRequest(command="land"), 10.0)
        assert res.ok


@pytest.mark.timeout(240)
def test_sigterm_in_flight_px4_lands_and_the_controller_exits_within_5_s():
    with Stack("--takeoff-alt", "2", "--hold", "120") as s:
        s.in_flight()
        s.controller.signal(signal.SIGTERM)
        t_sig = time.monotonic()
        wait_until(lambda: not s.controller.alive(), 20, "the controller to exit", period_s=0.1)
        assert time.monotonic() - t_sig < 5.0, s.logs()  # done once PX4 is seen landing
        assert s.controller.proc.returncode == 3, s.logs()
        last = s.status.snapshot()[-1]
        assert last.phase == "FAILSAFE" and last.done, s.logs()
        assert last.reason.startswith("controller stopping (SIGTERM) while armed; PX4 accepted LAND and lands by "
                                      "itself (mode AUTO_LAND)"), s.logs()
        # the judge is the sim: PX4 in AUTO_LAND straight from OFFBOARD, then on the ground, disarmed
        wait_until(lambda: any(t.armed and t.nav_state_name == "AUTO_LAND" for t in s.truth.snapshot()), 10,
                   "PX4 in AUTO_LAND (ground truth)")
        wait_until(lambda: s.last().on_ground and not s.last().armed, 60, "PX4 to land and disarm", period_s=0.2)
        armed_modes = {t.nav_state_name for t in s.truth.snapshot() if t.armed}
        assert armed_modes == {"OFFBOARD", "AUTO_LAND"}, armed_modes


@pytest.mark.timeout(240)
def test_someone_speaking_as_the_controller_on_an_open_mesh_ends_in_px4_landing():
    """The issue's attacker on an open mesh: setpoints under the controller's own source name,
    stamped 15 ms ahead at twice its rate, so the gate forwards them and refuses the controller's as
    duplicates. The forwarded count alone looks healthy; more under its name than it sent does
    not: the controller says so and PX4 lands (FAILSAFE). The impostor holds the hover thrust, so
    what is judged is the detection, not a fall."""
    from schemas.codec import encode
    from schemas.messages import AttitudeSetpoint
    from services.runtime.service import now_us

    with Stack("--takeoff-alt", "2", "--hold", "120") as s:
        s.in_flight()
        ours = s.setpoints.snapshot()[-1][1]
        key = s.client.key(keys.ATTITUDE_SETPOINT)
        t_end = time.monotonic() + 4.0
        n = 0
        while time.monotonic() < t_end and s.phase() != "FAILSAFE":
            n += 1
            s.client.session.put(key, encode(AttitudeSetpoint(
                t_us=now_us() + 15_000, seq=n, pub_us=now_us(), q_wxyz=ours.q_wxyz, thrust=ours.thrust,
                source=ours.source)))
            time.sleep(0.002)
        wait_until(lambda: s.phase() == "FAILSAFE", 10, "the controller to notice and hand over to PX4", period_s=0.1)
        reason = s.status.snapshot()[-1].reason
        assert f"someone else sends setpoints as {ours.source!r}" in reason, reason
        wait_until(lambda: any(t.armed and t.nav_state_name == "AUTO_LAND" for t in s.truth.snapshot()), 10,
                   "PX4 in AUTO_LAND (ground truth)")
        wait_until(lambda: s.last().on_ground and not s.last().armed, 60, "PX4 to land and disarm", period_s=0.2)
