"""The command desk: one vehicle command request in, PX4's final verdict out.

In order: who asked (the command key's one identity), who may ask for what
(``commands.authorise``: a forced arm, a safety parameter, a forced disarm in the air only from an
operator), the request planned into a MAVLink transaction
(``commands.plan_request``), refused if it waited too long on the mesh or the link is down, then
run through the scheduler (``run``: one transaction per command, BUSY rules) and answered with
PX4's acks and reason texts. Every answer is logged with who asked. No sockets, no Zenoh and no
clock of its own: the shell's queryables call :meth:`CommandDesk.answer`, and the clocks and the
log come in as ports (``mono_s`` monotonic seconds, ``wall_us`` host wall clock µs).
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from schemas.messages import VehicleCommandRequest, VehicleCommandResult
from services.px4_bridge import commands
from services.runtime import security


class CommandDesk:
    def __init__(self, run: Callable[[commands.CommandSpec, float | None], commands.Outcome],
                 link_down: Callable[[], str], vehicle, param_types: dict[str, int], stats: dict[str, int],
                 log: logging.Logger, attempts: int, confirm: bool, mesh_authenticated: bool, *,
                 mono_s: Callable[[], float], wall_us: Callable[[], int], vehicle_id: str = "1") -> None:
        self._run = run
        self._link_down = link_down  # "" when the link is up, else why not
        self._vehicle = vehicle  # the vehicle's state as PX4 last said it (armed, landed state)
        self._param_types = param_types  # learnt from PX4's answers, for PARAM_SET's encoding
        self._stats = stats  # the shell's counters: commands, commands_ok, _busy, _expired, _unauthorised
        self._log = log
        self._attempts = attempts
        self._confirm = confirm
        self._mesh = "authenticated" if mesh_authenticated else "open"
        self._vehicle_id = vehicle_id  # our key prefix's: the controller that may ask here is this vehicle's
        self._mono_s = mono_s
        self._wall_us = wall_us

    def answer(self, req: VehicleCommandRequest, asked_on: str = commands.CONTROLLER_KEY) -> VehicleCommandResult:
        t0 = self._mono_s()
        stats = self._stats
        stats["commands"] += 1
        # who asked: the key's one asker, which the mesh authenticates (each command key is one
        # identity's alone); on an open mesh that is only the sender's claim, and the log says so.
        # The request's own ``requester`` is the sender's word: logged beside it, never trusted.
        identity = commands.ASKER.get(asked_on, "?")
        who = security.identity(identity, self._vehicle_id) if identity in security.VEHICLE_ROLES else identity
        asker = {"requester": who if self._mesh == "authenticated" else f"{who} (unauthenticated)",
                 "asked_on": asked_on, "declared": req.requester or "", "mesh": self._mesh}
        stats[f"commands_from_{identity}"] = stats.get(f"commands_from_{identity}", 0) + 1
        refusal = commands.authorise(req.command, force=req.force, in_air=req.in_air, asked_on=asked_on,
                                     armed=self._vehicle.armed, landed_state=self._vehicle.landed_state,
                                     param_name=req.param_name)
        if refusal:
            stats["commands_unauthorised"] += 1
            stats[f"commands_refused_{identity}"] = stats.get(f"commands_refused_{identity}", 0) + 1
            self._log.warning("command %s refused: %s", req.command, refusal, extra={"fields": asker})
            return VehicleCommandResult(t_us=self._wall_us(), command=str(req.command), ok=False,
                                        result_name="UNAUTHORISED", message=refusal)
        plan = commands.plan_request(
            req.command, mode=req.mode, force=req.force, param_name=req.param_name, param_value=req.param_value,
            timeout_s=req.timeout_s, attempts=self._attempts, confirm=self._confirm, param_types=self._param_types,
        )
        if plan.spec is None:
            self._log.warning("command refused: %s", plan.error, extra={"fields": asker})
            return VehicleCommandResult(t_us=self._wall_us(), command=str(req.command), ok=False, message=plan.error)
        spec = plan.spec
        expired = commands.request_expired(req.pub_us, spec.timeout_s, self._wall_us())
        if expired:
            stats["commands_expired"] += 1
            self._log.warning("command refused: %s: %s", spec.what, expired, extra={"fields": asker})
            return VehicleCommandResult(t_us=self._wall_us(), command=req.command, ok=False, result_name="EXPIRED",
                                        message=f"{spec.what} not sent: {expired}")
        down = self._link_down()
        if down:
            self._log.warning("command refused: %s: link to PX4 is down (%s)", spec.what, down, extra={"fields": asker})
            return VehicleCommandResult(t_us=self._wall_us(), command=req.command, ok=False,
                                        message=f"link to PX4 is down ({down}); {spec.what} not sent")
        out = self._run(spec, t0)
        if out.ok:
            stats["commands_ok"] += 1
        elif out.result_name == "BUSY":
            stats["commands_busy"] += 1
        if out.param_type is not None:
            self._param_types[spec.param_name] = out.param_type
        self._log.info("command %s: %s", req.command, out.message,
                       extra={"fields": {"ok": out.ok, "result": out.result_name, "attempts": out.attempts,
                                         "elapsed_s": round(self._mono_s() - t0, 3), **asker}})
        return VehicleCommandResult(
            t_us=self._wall_us(), command=req.command, ok=out.ok, result=out.result, result_name=out.result_name,
            message=out.message, acks=out.acks, status_texts=out.status_texts, attempts=out.attempts,
            elapsed_s=out.elapsed_s, param_value=out.param_value,
        )
