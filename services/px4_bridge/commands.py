"""Vehicle commands as small state machines. Pure: the shell feeds in what arrives from PX4
(acks, parameter values, status texts, heartbeats) with the monotonic time, sends what the
machine asks it to send, and polls it; the machine decides when the answer is final.

What PX4 does that this handles (src/modules/mavlink/mavlink_receiver.cpp, src/modules/commander/
Commander.cpp; seen on PX4 SITL):

- COMMAND_LONG is answered by COMMAND_ACK. When none comes, the command is sent again (with
  ``confirmation`` counting up) up to ``attempts`` times within ``timeout_s``; then the reply
  is a clear timeout.
- MAV_CMD_DO_SET_MODE gets two acks: the MAVLink receiver's ACCEPTED first, then the
  commander's real verdict, so after a first ACCEPTED the machine waits for the second one (or a
  heartbeat already showing the mode, or ``verdict_window_s``). A verdict that comes later than
  the window, while the heartbeat confirmation is still pending, still decides: a refusal then
  is the answer, with its reason text.
- IN_PROGRESS means "wait for the final ack", not "resend".
- The status texts PX4 sends meanwhile ("Arming denied: ...") are collected; after a refusal
  the machine waits ``text_grace_s`` for the reason text, which may trail the ack.
- With confirmation on (the default), ``ok`` means PX4 accepted the command AND a HEARTBEAT showed
  the result (armed bit, custom_mode) within ``confirm_timeout_s`` and the request's timeout. An
  accepted command that no heartbeat confirms in time is ``ok=False`` with ``result`` ACCEPTED and
  a message saying so (whether the heartbeat said otherwise or none came at all): the caller must
  not assume a state the vehicle never reported. With confirmation off, the final ack decides.
- Parameters: PARAM_REQUEST_READ -> PARAM_VALUE; PARAM_SET (type learnt from a read first,
  value byte-wise as PX4 encodes integers) -> the PARAM_VALUE echo, compared with the request.
"""

from __future__ import annotations

import math
import re
import struct
from collections.abc import Callable
from dataclasses import dataclass, field

from schemas import keys, names
from services.px4 import mavlink as mav
from services.px4 import modes

COMMANDS = names.COMMANDS
_PARAM_NAME_RE = re.compile(r"^[A-Za-z0-9_]{1,16}$")


@dataclass
class CommandSpec:
    name: str  # the request's command ("arm", ...)
    what: str  # for messages: "arming", "mode change to OFFBOARD", ...
    kind: str = "command_long"  # or "param_get", "param_set"
    command: int = 0
    params: tuple[float, ...] = (0.0,) * 7
    double_ack: bool = False
    # HEARTBEAT confirmation: predicate(base_mode, custom_mode), the state we expect, and how to
    # describe what the heartbeat shows instead.
    confirm: Callable[[int, int], bool] | None = None
    confirm_label: str = ""
    describe: Callable[[int, int], str] | None = None
    param_name: str = ""
    param_value: float | None = None
    param_type: int | None = None
    timeout_s: float = 3.0
    attempts: int = 3
    verdict_window_s: float = 1.0
    text_grace_s: float = 0.3
    confirm_timeout_s: float = 2.5
    # while a heartbeat confirmation is awaited, ask for one (MAV_CMD_REQUEST_MESSAGE HEARTBEAT)
    # this often: PX4 streams HEARTBEAT at 1 Hz and refuses a faster interval, but answers the
    # request at once, so an arm or mode change is confirmed in ~20 ms instead of up to 1 s (0: off)
    heartbeat_request_s: float = 0.05


@dataclass
class Send:
    """Something to transmit now."""

    kind: str  # "command_long", "param_request_read", "param_set", "request_heartbeat"
    command: int = 0
    params: tuple[float, ...] = ()
    confirmation: int = 0
    param_name: str = ""
    param_raw: bytes = b""
    param_type: int = 0


@dataclass
class Outcome:
    ok: bool
    result: int = -1
    result_name: str = "NONE"
    message: str = ""
    acks: list[int] = field(default_factory=list)
    status_texts: list[str] = field(default_factory=list)
    attempts: int = 0
    elapsed_s: float = 0.0
    param_value: float | None = None
    param_type: int | None = None


def result_name(result: int) -> str:
    return mav.RESULT_NAMES.get(result, f"RESULT_{result}")


class Transaction:
    """One command from first send to final answer."""

    def __init__(self, spec: CommandSpec, now: float) -> None:
        self.spec = spec
        self.t0 = now
        self.deadline = now + spec.timeout_s
        self.state = "new"
        self.attempts = 0
        self.acks: list[int] = []
        self.texts: list[str] = []
        self.final: int | None = None
        self.outcome: Outcome | None = None
        self._last_send = now
        self._resend_s = max(0.15, spec.timeout_s / max(1, spec.attempts))
        self._phase_deadline = self.deadline
        self._mismatch: str | None = None
        self._confirm_t0 = now
        self._param_value: float | None = None
        self._param_type: int | None = spec.param_type
        self._set_raw = b""
        self._hb_request_next = now

    @property
    def done(self) -> bool:
        return self.outcome is not None

    # --- sending ------------------------------------------------------------------------

    def _send(self, now: float, what: Send) -> Send:
        self.attempts += 1
        self._last_send = now
        return what

    def _first_send(self) -> Send:
        s = self.spec
        if s.kind == "command_long":
            return Send("command_long", command=s.command, params=s.params, confirmation=0)
        if s.kind == "param_get" or (s.kind == "param_set" and self._param_type is None):
            return Send("param_request_read", param_name=s.param_name)
        return self._param_set_send()

    def _param_set_send(self) -> Send:
        return Send("param_set", param_name=self.spec.param_name, param_raw=self._set_raw,
                    param_type=self._param_type or mav.MAV_PARAM_TYPE_REAL32)

    def start(self, now: float) -> Send | None:
        s = self.spec
        if s.kind == "command_long":
            self.state = "await_ack"
        elif s.kind == "param_get":
            self.state = "await_param"
        elif self._param_type is None:
            self.state = "await_type"
        else:
            err = self._prepare_set()
            if err:
                self._finish(False, message=err)
                return None
            self.state = "await_echo"
        return self._send(now, self._first_send())

    def poll(self, now: float) -> Send | None:
        if self.done:
            return None
        st = self.state
        if st in ("await_ack", "await_param", "await_type", "await_echo"):
            if now >= self.deadline:
                self._finish_timeout(now)
                return None
            if now - self._last_send >= self._resend_s and self.attempts < self.spec.attempts:
                return self._resend(now)
            return None
        if st == "await_verdict":
            if now >= self._phase_deadline:
                # only the receiver's ACCEPTED came: take it as final and confirm by heartbeat
                self._final(mav.MAV_RESULT_ACCEPTED, now)
            return self._heartbeat_request(now)
        if st == "in_progress":
            if now >= self.deadline:
                self._finish(False, mav.MAV_RESULT_IN_PROGRESS, now=now,
                             message=f"PX4 is still executing {self.spec.what} (IN_PROGRESS) after "
                                     f"{now - self.t0:.1f} s")
            return None
        if st == "confirm":
            if now >= self._phase_deadline:
                self._finish_confirm(now)
                return None
            return self._heartbeat_request(now)
        if st == "grace" and now >= self._phase_deadline:
            self._finish_refused(now)
        return None

    def _heartbeat_request(self, now: float) -> Send | None:
        """Ask PX4 for a heartbeat now (not counted as an attempt of the command)."""
        period = self.spec.heartbeat_request_s
        if self.spec.confirm is None or period <= 0 or now < self._hb_request_next:
            return None
        self._hb_request_next = now + period
        return Send("request_heartbeat")

    def _resend(self, now: float) -> Send:
        s = self.spec
        if self.state == "await_ack":
            return self._send(now, Send("command_long", command=s.command, params=s.params,
                                        confirmation=min(255, self.attempts)))
        if self.state in ("await_param", "await_type"):
            return self._send(now, Send("param_request_read", param_name=s.param_name))
        return self._send(now, self._param_set_send())

    # --- inputs -------------------------------------------------------------------------

    def on_ack(self, command: int, result: int, now: float) -> Send | None:
        if self.done or self.spec.kind != "command_long" or command != self.spec.command:
            return None
        self.acks.append(result)
        st = self.state
        if st == "await_ack":
            if result == mav.MAV_RESULT_IN_PROGRESS:
                self.state = "in_progress"
            elif self.spec.double_ack and result == mav.MAV_RESULT_ACCEPTED:
                self.state = "await_verdict"
                self._phase_deadline = min(self.deadline, now + self.spec.verdict_window_s)
            else:
                self._final(result, now)
        elif st == "await_verdict" or (st == "in_progress" and result != mav.MAV_RESULT_IN_PROGRESS):
            self._final(result, now)
        elif (st == "confirm" and self.spec.double_ack and len(self.acks) == 2
              and result not in (mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_IN_PROGRESS)):
            # the commander's verdict, later than the verdict window: it is the answer
            self._final(result, now)
        return None

    def on_statustext(self, text: str, now: float) -> None:
        if not self.done:
            self.texts.append(text)

    def on_heartbeat(self, base_mode: int, custom_mode: int, now: float) -> None:
        if self.done or self.spec.confirm is None:
            return
        if self.state == "await_verdict" and self.spec.confirm(base_mode, custom_mode):
            self.final = mav.MAV_RESULT_ACCEPTED
            self._finish_ok(now, confirmed=True)
        elif self.state == "confirm":
            if self.spec.confirm(base_mode, custom_mode):
                self._finish_ok(now, confirmed=True)
            else:
                self._mismatch = self.spec.describe(base_mode, custom_mode) if self.spec.describe else "otherwise"

    def on_param_value(self, name: str, raw4: bytes, param_type: int, now: float) -> Send | None:
        if self.done or name != self.spec.param_name:
            return None
        st = self.state
        value = mav.decode_param_value(raw4, param_type)
        if st == "await_param":
            self._param_value, self._param_type = value, param_type
            self.final = mav.MAV_RESULT_ACCEPTED
            self._finish(True, mav.MAV_RESULT_ACCEPTED, now=now,
                         message=f"PX4 reports {name} = {_fmt_value(value, param_type)}")
        elif st == "await_type":
            self._param_type = param_type
            err = self._prepare_set()
            if err:
                self._finish(False, now=now, message=err)
                return None
            self.state = "await_echo"
            return self._send(now, self._param_set_send())
        elif st == "await_echo":
            self._param_value, self._param_type = value, param_type
            want = self.spec.param_value
            if raw4 == self._set_raw or (not mav.is_integer_param_type(param_type) and want is not None
                                         and math.isclose(value, want, rel_tol=1e-6, abs_tol=1e-9)):
                self._finish(True, mav.MAV_RESULT_ACCEPTED, now=now,
                             message=f"PX4 set {name} = {_fmt_value(value, param_type)}")
            else:
                self._finish(False, mav.MAV_RESULT_FAILED, now=now,
                             message=f"PX4 kept {name} = {_fmt_value(value, param_type)} "
                                     f"(asked for {_fmt_value(want, param_type)})")
        return None

    def _prepare_set(self) -> str:
        want = self.spec.param_value
        t = self._param_type or mav.MAV_PARAM_TYPE_REAL32
        if want is None or not math.isfinite(want):
            return f"set_param {self.spec.param_name}: value must be a finite number"
        if mav.is_integer_param_type(t):
            if want != int(want):
                return f"{self.spec.param_name} is an integer parameter; {want} is not an integer"
            if not -(2**31) <= want < 2**31:
                return f"{self.spec.param_name}: {want} does not fit in an int32"
        else:
            try:
                struct.pack("<f", want)
            except OverflowError:
                return f"{self.spec.param_name}: {want} does not fit in a float32"
        self._set_raw = mav.encode_param_value(want, t)
        return ""

    # --- finishing ----------------------------------------------------------------------

    def _final(self, result: int, now: float) -> None:
        self.final = result
        if result == mav.MAV_RESULT_ACCEPTED:
            if self.spec.confirm is None:
                self._finish_ok(now, confirmed=False)
            else:
                self.state = "confirm"
                self._confirm_t0 = now
                self._phase_deadline = min(self.deadline, now + self.spec.confirm_timeout_s)
        else:
            self.state = "grace"
            self._phase_deadline = min(self.deadline, now + self.spec.text_grace_s)
            if self._phase_deadline <= now:  # no time left to wait for a reason text
                self._finish_refused(now)

    def _texts_suffix(self) -> str:
        return (": " + "; ".join(self.texts[-6:])) if self.texts else ""

    def _finish_ok(self, now: float, confirmed: bool) -> None:
        s = self.spec
        msg = f"PX4 accepted {s.what}" + (f"; heartbeat confirms {s.confirm_label}" if confirmed else "")
        self._finish(True, mav.MAV_RESULT_ACCEPTED, now=now, message=msg)

    def _finish_confirm(self, now: float) -> None:
        """The confirmation phase ran out without a heartbeat showing the expected state: never ok."""
        waited = now - self._confirm_t0
        if self._mismatch is None:
            why = f"no heartbeat from PX4 confirmed {self.spec.confirm_label} within {waited:.1f} s"
        else:
            why = f"its heartbeat still reports {self._mismatch} after {waited:.1f} s"
        self._finish(False, mav.MAV_RESULT_ACCEPTED, now=now,
                     message=f"PX4 accepted {self.spec.what} but {why}{self._texts_suffix()}")

    def _finish_refused(self, now: float) -> None:
        r = self.final if self.final is not None else -1
        self._finish(False, r, now=now,
                     message=f"PX4 refused {self.spec.what} ({result_name(r)}){self._texts_suffix()}")

    def _finish_timeout(self, now: float) -> None:
        s = self.spec
        if s.kind == "command_long":
            cmd = mav.COMMAND_NAMES.get(s.command, f"command {s.command}")
            what = f"no COMMAND_ACK for {cmd}"
        elif self.state == "await_echo":
            what = f"no PARAM_VALUE echo for {s.param_name}"
        else:
            what = f"no PARAM_VALUE for {s.param_name} (unknown parameter?)"
        self._finish(False, -1, "TIMEOUT", now=now,
                     message=f"no answer from PX4 to {s.what}: {what} after {self.attempts} attempt(s) in "
                             f"{now - self.t0:.1f} s{self._texts_suffix()}")

    def _finish(self, ok: bool, result: int = -1, name: str | None = None, now: float | None = None,
                message: str = "") -> None:
        if self.outcome is not None:
            return
        self.state = "done"
        elapsed = (now - self.t0) if now is not None else 0.0
        self.outcome = Outcome(
            ok=ok, result=result, result_name=name or (result_name(result) if result >= 0 else "NONE"),
            message=message, acks=list(self.acks), status_texts=list(self.texts), attempts=self.attempts,
            elapsed_s=round(max(0.0, elapsed), 4), param_value=self._param_value, param_type=self._param_type,
        )


def _fmt_value(value: float | None, param_type: int | None) -> str:
    if value is None:
        return "?"
    if param_type is not None and mav.is_integer_param_type(param_type):
        return str(int(value))
    return f"{value:g}"


# --- requests to specs ----------------------------------------------------------------------


def _armed_state(base_mode: int, _custom: int) -> str:
    return "armed" if modes.is_armed(base_mode) else "disarmed"


def _mode_state(base_mode: int, custom_mode: int) -> str:
    return modes.nav_state_from_heartbeat(base_mode, custom_mode)[1]


def _is_mode(main: int, sub: int) -> Callable[[int, int], bool]:
    def pred(base_mode: int, custom_mode: int) -> bool:
        return bool(base_mode & modes.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) and \
            modes.unpack_custom_mode(custom_mode) == (main, sub)

    return pred


def _landing_or_disarmed(base_mode: int, custom_mode: int) -> bool:
    return (not modes.is_armed(base_mode)) or _is_mode(modes.MAIN_AUTO, modes.SUB_AUTO_LAND)(base_mode, custom_mode)


MIN_TIMEOUT_S = 0.1  # shorter: no round trip to PX4 could make it
MAX_TIMEOUT_S = 60.0  # longer: nobody is waiting that long for an arm or a mode change


def _is_finite(v: object) -> bool:
    try:
        return math.isfinite(v)  # type: ignore[arg-type]
    except TypeError:
        return False


def check_timeout(timeout_s: object) -> str:
    """'' when ``timeout_s`` is a sensible command timeout, else why not."""
    if isinstance(timeout_s, bool) or not _is_finite(timeout_s):
        return f"timeout_s {timeout_s!r} must be a finite number of seconds"
    if timeout_s <= 0:
        return f"timeout_s {timeout_s!r} must be positive"
    if timeout_s < MIN_TIMEOUT_S:
        return f"timeout_s {timeout_s!r} is too short for a round trip to PX4 (at least {MIN_TIMEOUT_S:g} s)"
    if timeout_s > MAX_TIMEOUT_S:
        return f"timeout_s {timeout_s!r} is absurd for a vehicle command (at most {MAX_TIMEOUT_S:g} s)"
    return ""


def request_expired(pub_us: int, timeout_s: float, now_us: int) -> str:
    """'' when a request sent at ``pub_us`` (the sender's wall clock, µs; 0 = unknown) may still be
    sent to the vehicle at ``now_us``; else why not. A request older than its own timeout has been
    given up by its caller: sending it now would act on the vehicle long after anyone waits for it.
    (Compares two hosts' wall clocks: a sender whose clock lags ours by more than timeout_s has all
    its requests refused here, and the message says so.)"""
    if not pub_us or pub_us <= 0:
        return ""
    age_s = (now_us - pub_us) / 1e6
    if age_s > timeout_s:
        return (f"expired before it could be sent: the request is {age_s:.1f} s old, its timeout_s is "
                f"{timeout_s:g} s (queued behind other commands, or the sender's clock is behind ours)")
    return ""


# the two command keys a request can come on; the mesh's access control gives each to one identity,
# so the key is who asked (authenticated on a secured mesh; the sender's claim on an open one)
CONTROLLER_KEY = keys.VEHICLE_COMMAND.name
OPERATOR_KEY = keys.OPERATOR_COMMAND.name
ASKER: dict[str, str] = {t.name: t.readers[0] for t in (keys.VEHICLE_COMMAND, keys.OPERATOR_COMMAND)}
assert all(len(t.readers) == 1 for t in (keys.VEHICLE_COMMAND, keys.OPERATOR_COMMAND)), "one asker per command key"

# Parameters that switch a failsafe or a safety check off or change what it does: only an operator
# sets them. PX4: src/modules/commander/commander_params.c (COM_*), src/modules/navigator/
# navigator_params.c and geofence_params.c (NAV_*, GF_*), src/modules/commander/
# commander_params.c's circuit breakers (CBRK_*: every one disables a check).
SAFETY_PARAMS = frozenset({
    "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_DL_LOSS_T", "COM_RC_LOSS_T", "COM_RCL_EXCEPT", "COM_DISARM_LAND",
    "COM_DISARM_PRFLT", "COM_LOW_BAT_ACT", "COM_ARM_WO_GPS", "COM_FAIL_ACT_T", "COM_POSCTL_NAVL",
    "NAV_DLL_ACT", "NAV_RCL_ACT", "GF_ACTION", "GF_MAX_HOR_DIST", "GF_MAX_VER_DIST", "BAT_CRIT_THR", "BAT_EMERGEN_THR",
})


def is_safety_param(name: object) -> bool:
    return isinstance(name, str) and (name.upper() in SAFETY_PARAMS or name.upper().startswith("CBRK_"))


def authorise(command: str, *, force: bool, in_air: bool, asked_on: str, armed: bool, landed_state: int,
              param_name: object = None) -> str:
    """Who may ask what: a refusal reason, or "" when the request may go to PX4.

    Only an operator, on the operator key (the mesh's access control lets only the operator
    identity query it), asks what skips or weakens a safety check: a forced arm (PX4's pre-flight
    checks skipped: commander ARM_FORCE_MAGIC), a safety parameter set (SAFETY_PARAMS: COM_OF_LOSS_T
    0 turns the offboard-loss failsafe off), and a forced disarm while PX4 does not say ON_GROUND
    (an unknown landed state counts as airborne), which drops the vehicle: that one also needs
    ``in_air``, the explicit "I know it falls". (Flight termination is no command of ours.)"""
    if in_air and asked_on != OPERATOR_KEY:
        return "in_air is an operator's flag: ask on the operator command key (flightstack cmd)"
    name = command.strip().lower() if isinstance(command, str) else ""
    if asked_on != OPERATOR_KEY:
        if name == "arm" and force:
            return "a forced arm skips PX4's pre-flight checks: only an operator may ask (refused)"
        if name == "set_param" and is_safety_param(param_name):
            return (f"{str(param_name).upper()} is a safety parameter (a failsafe or a check): only an operator may "
                    "set it (refused)")
    disarm = name == "disarm"
    airborne = landed_state != mav.MAV_LANDED_STATE_ON_GROUND
    if disarm and force and armed and airborne:
        if asked_on != OPERATOR_KEY:
            return "a forced disarm while PX4 is not landed drops the vehicle: only an operator may ask (refused)"
        if not in_air:
            landed = mav.LANDED_STATE_NAMES.get(landed_state, str(landed_state))
            return (f"a forced disarm while PX4 is not landed ({landed}) drops the vehicle: "
                    "repeat with --in-air if that is what you want")
    return ""


@dataclass
class Plan:
    spec: CommandSpec | None = None
    error: str = ""


def plan_request(command: str, *, mode: str | None = None, force: bool = False, param_name: str | None = None,
                 param_value: float | None = None, timeout_s: float = 3.0, attempts: int = 3,
                 confirm: bool = True, param_types: dict[str, int] | None = None) -> Plan:
    """A VehicleCommandRequest's fields -> the spec to run, or a clear error (never raises)."""
    if not isinstance(command, str) or command.strip().lower() not in COMMANDS:
        return Plan(error=f"unknown command {command!r}; use one of {', '.join(COMMANDS)}")
    command = command.strip().lower()
    err = check_timeout(timeout_s)
    if err:
        return Plan(error=f"{command}: {err}")
    if param_value is not None and not _is_finite(param_value):
        return Plan(error=f"{command}: param_value {param_value!r} must be a finite number")
    common = {"timeout_s": float(timeout_s), "attempts": max(1, attempts)}
    if command in ("arm", "disarm"):
        arm = command == "arm"
        what = ("forced " if force else "") + ("arming" if arm else "disarming")
        spec = CommandSpec(
            command, what, command=mav.MAV_CMD_COMPONENT_ARM_DISARM,
            params=(1.0 if arm else 0.0, mav.ARM_FORCE_MAGIC if force else 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
            confirm=(lambda b, _c: modes.is_armed(b)) if arm else (lambda b, _c: not modes.is_armed(b)),
            confirm_label="armed" if arm else "disarmed", describe=_armed_state, **common,
        )
    elif command == "set_mode":
        req = modes.resolve_mode(mode)
        if req is None:
            return Plan(error=f"unknown mode {mode!r}; PX4 modes: {', '.join(modes.SET_MODE_NAMES)}")
        spec = CommandSpec(
            command, f"mode change to {req.name}", command=mav.MAV_CMD_DO_SET_MODE,
            params=(float(modes.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(req.main_mode), float(req.sub_mode),
                    0.0, 0.0, 0.0, 0.0),
            double_ack=True, confirm=_is_mode(req.main_mode, req.sub_mode),
            confirm_label=modes.nav_state_from_mode(req.main_mode, req.sub_mode)[1], describe=_mode_state, **common,
        )
    elif command == "land":
        nan = float("nan")
        spec = CommandSpec(
            command, "land", command=mav.MAV_CMD_NAV_LAND, params=(0.0, 0.0, 0.0, nan, nan, nan, nan),
            confirm=_landing_or_disarmed, confirm_label="AUTO_LAND", describe=_mode_state, **common,
        )
    else:
        if not param_name or not isinstance(param_name, str) or not _PARAM_NAME_RE.match(param_name):
            return Plan(error=f"{command}: param_name {param_name!r} must be 1-16 characters of A-Z, 0-9, _")
        name = param_name.upper()
        if command == "get_param":
            spec = CommandSpec(command, f"get_param {name}", kind="param_get", param_name=name, **common)
        else:
            if param_value is None:
                return Plan(error=f"set_param {name}: param_value {param_value!r} must be a finite number")
            spec = CommandSpec(command, f"set_param {name} = {param_value:g}", kind="param_set", param_name=name,
                               param_value=float(param_value), param_type=(param_types or {}).get(name), **common)
    if not confirm:
        spec.confirm = None
    return Plan(spec=spec)


def stream_interval_spec(msg_id: int, msg_name: str, rate_hz: float, timeout_s: float = 1.5,
                         attempts: int = 3) -> CommandSpec:
    """MAV_CMD_SET_MESSAGE_INTERVAL: param1 message id, param2 interval in µs (-1 disables)."""
    interval = -1.0 if rate_hz <= 0 else round(1e6 / rate_hz)
    return CommandSpec("stream", f"stream rate {msg_name} {rate_hz:g} Hz", command=mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                       params=(float(msg_id), float(interval), 0.0, 0.0, 0.0, 0.0, 0.0), timeout_s=timeout_s,
                       attempts=attempts)
