"""The one runtime every service runs in: a Zenoh session, typed pub/sub and queries over the
schemas, a liveliness token, a health key, structured logs and clean shutdown.

Typical shell of a service::

    def main(conf: SimConfig) -> int:
        with Service("sim", conf.runtime) as svc:
            truth = svc.publisher(keys.GROUND_TRUTH)
            svc.subscribe(keys.ATTITUDE_SETPOINT, on_setpoint)
            while not svc.stopping:
                ...
                svc.wait(0.01)
        return 0

SIGTERM and SIGINT set ``svc.stop_event`` (zenoh-python would otherwise die on SIGTERM without
running ``finally``); leaving the ``with`` block undeclares everything, closes the session and
flushes the logs.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import signal
import threading
import time
from collections.abc import Callable
from typing import Any, TypeVar

import zenoh

from schemas import keys
from schemas.codec import DecodeError, decode, encode
from schemas.keys import Topic
from schemas.messages import Message, ServiceStatus
from services.runtime import lifeline, memory, security
from services.runtime.config import RuntimeConfig
from services.runtime.log import RateLimitedLog, setup_logging

T = TypeVar("T", bound=Message)


def now_us() -> int:
    """Host wall clock in microseconds (the ``pub_us`` clock)."""
    return time.time_ns() // 1000


def mono_s() -> float:
    return time.monotonic()


# A key expression with a wildcard (uav/1/**, uav/*/cmd/x, cmd/x$*) reaches every key it matches,
# but the access control judges a message by its own key: a deny of uav/1/cmd/attitude_setpoint
# does not cover a put on uav/1/** (Zenoh's rules match keys that include the message's). Our keys
# are all concrete, so a sample or query that is not is refused and counted, never acted on.
# Zenoh's own close waits up to 10 s on a link that stalls (eclipse-zenoh/zenoh#2675: a lossy or
# slow link at close): longer than a launcher waits after SIGTERM. Past this, the service leaves the
# close to the process's exit; everything it recorded or logged is written before.
SESSION_CLOSE_TIMEOUT_S = 2.0
WILDCARD_REFUSED = "a wildcard key expression: refused (no publisher of ours uses one)"


def concrete_key(key: str) -> bool:
    return "*" not in key and "$" not in key


class QueryError(RuntimeError):
    """A query that got no usable reply (timeout, no queryable, undecodable reply)."""


def _handler(fn: Callable[[zenoh.Sample], None], direct: bool) -> Any:
    """A subscriber's handler: ``fn`` on Zenoh's own thread (direct) or zenoh-python's default."""
    return zenoh.handlers.Callback(fn, indirect=False) if direct else fn


class TypedPublisher:
    """Publishes one schema on one key; fills ``seq`` and ``pub_us``."""

    def __init__(self, service: Service, key: str, schema: type[Message], **opts: Any) -> None:
        self.key = key
        self.schema = schema
        self._pub = service.session.declare_publisher(key, **opts)
        self._seq = 0
        self._lock = threading.Lock()
        self.sent = 0

    def put(self, msg: Message) -> None:
        if not isinstance(msg, self.schema):
            raise TypeError(f"{self.key} carries {self.schema.__name__}, not {type(msg).__name__}")
        with self._lock:
            self._seq += 1
            msg.seq = self._seq
            msg.pub_us = now_us()
            self._pub.put(encode(msg))
            self.sent += 1

    def undeclare(self) -> None:
        self._pub.undeclare()


class Service:
    """A running service: use as a context manager."""

    def __init__(self, name: str, config: RuntimeConfig, install_signal_handlers: bool = True) -> None:
        self.name = name
        self.config = config
        self.vehicle = config.vehicle
        self.log = setup_logging(name, config.log_level, config.log_format)
        self.stop_event = threading.Event()
        self.rejected: dict[str, int] = {}
        self.counters: dict[str, float] = {}
        self.state = "starting"
        self.detail = ""
        self._reject_log = RateLimitedLog(self.log)
        self._declared: list[Any] = []
        self._publishers: list[TypedPublisher] = []
        self._threads: list[threading.Thread] = []
        self._on_stop: list[Callable[[], None]] = []
        self._install_signals = install_signal_handlers
        self._lock = threading.Lock()
        self.session: zenoh.Session | None = None
        self.exit_reason = ""
        self.failed_thread: str | None = None  # the name of a spawned thread that raised (the service stops)
        self.mmap_fixed = False  # glibc's mmap threshold fixed (memory.py), set on entering
        self.rt_priority = 0  # the SCHED_FIFO priority in effect, set on entering

    # --- lifecycle ----------------------------------------------------------------------

    def __enter__(self) -> Service:
        self.mmap_fixed = memory.fix_mmap_threshold()  # before the session's buffers: see memory.py
        if self._install_signals and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
                signal.signal(sig, self._on_signal)
            lifeline.hold_to_parent()  # started by a launcher: a controlled stop when it dies
        if self.config.identity:
            # Zenoh's own word on every link it refuses (no certificate, one of another CA, not TLS)
            zenoh.init_log_from_env_or("zenoh_link_tls::unicast=warn")
        else:
            self.log.warning("open mesh: no credentials, so any Zenoh session that reaches this one can publish "
                             "and command; give --credentials DIR (flightstack credentials DIR)")
        self.rt_priority = self._set_rt_priority(self.config.rt_priority)  # before Zenoh's threads: they inherit it
        self.session = self._open_session()
        self._token = self.session.liveliness().declare_token(keys.liveliness_key(self.vehicle, self.name))
        self._health_pub = self.publisher(keys.SERVICE_STATUS, key=keys.health_key(self.vehicle, self.name))
        self.spawn(self._health_loop, name="health")
        self.log.info(
            "started",
            extra={"fields": {"vehicle": self.vehicle, "pid": os.getpid(),
                              "identity": self.config.identity or "none (open mesh)",
                              "rt_priority": self.rt_priority,
                              "mode": self.config.zenoh.get("mode"),
                              "listen": ",".join(self.config.zenoh.get("listen", {}).get("endpoints", [])),
                              "connect": ",".join(self.config.zenoh.get("connect", {}).get("endpoints", []))}},
        )
        self.state = "running"
        return self

    def _set_rt_priority(self, priority: int) -> int:
        """SCHED_FIFO for this thread and every thread started after it (Zenoh's, ours); the kernel's
        real-time throttling (sched_rt_runtime_us) still leaves the rest of the machine 5 %. The
        priority in effect (0 when refused: the service runs on, at normal priority, and says so)."""
        if priority <= 0:
            return 0
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except (OSError, AttributeError) as exc:
            self.log.warning("real-time priority %d refused (%s): running at normal priority (needs CAP_SYS_NICE or "
                             "an rtprio limit, e.g. ulimit -r %d; FLIGHTSTACK_LOOP_RT_PRIORITY=0 asks for none)",
                             priority, exc, priority)
            return 0
        return priority

    def _open_session(self) -> zenoh.Session:
        """Open the session; in client mode wait for the router (a client cannot start without
        one), retrying until it answers or the service is told to stop."""
        mode = self.config.zenoh.get("mode", "peer")
        delay_s = 0.25
        while True:
            try:
                return zenoh.open(zenoh.Config.from_json5(self.config.zenoh_json()))
            except zenoh.ZError as exc:
                if mode != "client":
                    raise
                refusal = self._credentials_refused()
                if refusal:
                    self.log.error("%s: make this node's credentials with the deployment's others "
                                   "(flightstack credentials DIR, the same DIR for every node)", refusal)
                    raise SystemExit(2) from None
                self.log.warning("no router reachable yet, retrying in %.1f s: %s", delay_s, exc)
            if self.stop_event.wait(delay_s):
                self.log.info("stopped before a router was reachable (%s)", self.exit_reason)
                raise SystemExit(0)
            delay_s = min(2.0, delay_s * 2)

    def _credentials_refused(self) -> str:
        """Why the router refuses this node's certificate ("" if it does not, or is not up yet)."""
        tls = self.config.zenoh.get("transport", {}).get("link", {}).get("tls")
        if not tls:
            return ""
        for endpoint in self.config.zenoh.get("connect", {}).get("endpoints", []):
            why = security.tls_refusal(endpoint, tls)
            if why:
                return why
        return ""

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is not None and exc_type not in (KeyboardInterrupt, SystemExit):
            self.log.error("stopping on error: %s: %s", exc_type.__name__, exc, exc_info=(exc_type, exc, tb))
        self.close()

    def close(self) -> None:
        if self.session is None:
            return
        self.state = "stopping"
        self.stop_event.set()
        for fn in reversed(self._on_stop):
            try:
                fn()
            except Exception:
                self.log.exception("shutdown hook failed")
        for t in self._threads:
            t.join(timeout=2.0)
        # subscriptions and queryables first (their callbacks publish), then the last words: how
        # many messages each key carried, for a reader of the log to compare with what arrived
        # (bench/bench_soak.py counts the recording against them), then the publishers
        publishers = [e for e in self._declared if isinstance(e, TypedPublisher)]
        self._undeclare(e for e in reversed(self._declared) if not isinstance(e, TypedPublisher))
        if publishers:
            if hasattr(self, "_health_pub"):
                self.publish_health()  # the final counters, every input counted
            sent = {p.key: p.sent for p in publishers}
            self.log.info("published %s", json.dumps(sent, sort_keys=True, separators=(",", ":")))
        step = ["undeclaring the publishers"]

        def teardown() -> None:
            self._undeclare(reversed(publishers))
            step[0] = "undeclaring the liveliness token"
            self._undeclare([self._token])
            step[0] = "closing the session"
            try:
                session.close()
            except Exception as exc:  # zenoh's own timeout: said, the process still ends
                self.log.warning("Zenoh session close: %s", exc)
            step[0] = ""

        session, self.session = self.session, None
        closer = threading.Thread(target=teardown, name="zenoh-close", daemon=True)
        closer.start()
        closer.join(SESSION_CLOSE_TIMEOUT_S)
        if closer.is_alive():
            self.log.warning("Zenoh did not finish %s within %.0f s (a stalled link?); not waiting for it",
                             step[0], SESSION_CLOSE_TIMEOUT_S)
        self.log.info("stopped%s", f" ({self.exit_reason})" if self.exit_reason else "")
        for h in logging.getLogger().handlers:
            h.flush()

    @staticmethod
    def _undeclare(entities) -> None:
        for entity in entities:
            try:
                entity.undeclare()
            except Exception:
                pass

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self.exit_reason = signal.Signals(signum).name
        self.stop_event.set()

    @property
    def stopping(self) -> bool:
        return self.stop_event.is_set()

    def wait(self, timeout_s: float) -> bool:
        """Sleep up to ``timeout_s``; True when the service is stopping."""
        return self.stop_event.wait(timeout_s)

    def run_forever(self) -> None:
        while not self.stop_event.wait(0.5):
            pass

    def stop(self, reason: str = "") -> None:
        self.exit_reason = reason or self.exit_reason
        self.stop_event.set()

    def on_stop(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` at shutdown, before the session closes (flush files, send last messages)."""
        self._on_stop.append(fn)

    def spawn(self, target: Callable[[], None], name: str) -> threading.Thread:
        """A daemon thread that is joined at shutdown; it should return once ``stopping``."""

        def guarded() -> None:
            try:
                target()
            except Exception:
                self.log.exception("thread %s failed; stopping the service", name)
                self.exit_reason = f"thread {name} failed"
                self.failed_thread = name
                self.stop_event.set()

        t = threading.Thread(target=guarded, name=f"{self.name}-{name}", daemon=True)
        t.start()
        self._threads.append(t)
        return t

    # --- health -------------------------------------------------------------------------

    def set_state(self, state: str, detail: str = "") -> None:
        self.state = state
        self.detail = detail

    def _health_loop(self) -> None:
        next_trim = mono_s() + memory.TRIM_PERIOD_S
        while not self.stop_event.wait(self.config.health_period_s):
            if mono_s() >= next_trim:
                next_trim += memory.TRIM_PERIOD_S
                took_ms = memory.trim_heap()
                if took_ms is not None:
                    self.counters["heap_trim_ms"] = round(took_ms, 3)
            self.publish_health()

    def publish_health(self) -> None:
        with self._lock:
            rejected = dict(self.rejected)
        # as floats, the schema's type: a counter an input drove past 64 bits still goes out
        counters = {k: float(v) for k, v in list(self.counters.items())}
        counters["cpu_s"] = time.process_time()  # the process's CPU (user + system) since it started
        try:
            self._health_pub.put(
                ServiceStatus(t_us=now_us(), service=self.name, state=self.state, detail=self.detail,
                              identity=self.config.identity, rejected=rejected, counters=counters)
            )
        except Exception as exc:  # the health of a service is never what stops it
            self._reject_log.warning("health", "health not published: %s: %s", type(exc).__name__, exc)

    def count_rejection(self, key: str, reason: str) -> None:
        with self._lock:
            self.rejected[key] = self.rejected.get(key, 0) + 1
        self._reject_log.warning(key, "rejected payload on %s: %s", key, reason)

    # --- pub/sub ------------------------------------------------------------------------

    def key(self, topic: Topic) -> str:
        return topic.key(self.vehicle)

    @property
    def source_name(self) -> str:
        """Who this is on the mesh, as setpoints name their source: the identity (or the service's
        name on an open mesh) and this session's Zenoh id, so that two instances differ."""
        assert self.session is not None, "the session is not open"
        return f"{self.config.identity or self.name}@{str(self.session.info.zid())[:8]}"

    def publisher(self, topic: Topic, key: str | None = None, **opts: Any) -> TypedPublisher:
        opts.setdefault("reliability", zenoh.Reliability.BEST_EFFORT if topic.name in keys.BEST_EFFORT
                        else zenoh.Reliability.RELIABLE)
        pub = TypedPublisher(self, key or self.key(topic), topic.schema, **opts)
        self._declared.append(pub)
        return pub

    def subscribe(
        self,
        topic: Topic,
        callback: Callable[[Any], None],
        key: str | None = None,
        with_key: bool = False,
        direct: bool = False,
    ) -> Any:
        """Subscribe with decoding; a bad payload is counted and logged, never raised.

        ``direct``: the callback runs on Zenoh's receive thread itself (zenoh-python otherwise hands
        each sample to a Python thread of its own: one thread wake-up more, ~50-150 µs here). Only
        for a short callback that never blocks (no query, no wait, no blocking put): while it runs,
        nothing else arrives on that link."""
        keyexpr = key or self.key(topic)
        schema = topic.schema

        def on_sample(sample: zenoh.Sample) -> None:
            k = str(sample.key_expr)
            if not concrete_key(k):
                self.count_rejection(k, WILDCARD_REFUSED)
                return
            try:
                msg = decode(schema, sample.payload.to_bytes())
            except DecodeError as exc:
                self.count_rejection(k, str(exc))
                return
            try:
                if with_key:
                    callback(msg, k)
                else:
                    callback(msg)
            except Exception as exc:  # a bug must not stop the data: counted, logged with its traceback
                self.counters["callback_errors"] = self.counters.get("callback_errors", 0) + 1
                self._reject_log.error(("callback", k), "callback for %s failed: %s: %s", k, type(exc).__name__, exc)

        sub = self.session.declare_subscriber(keyexpr, _handler(on_sample, direct))
        self._declared.append(sub)
        return sub

    def subscribe_raw(self, keyexpr: str, callback: Callable[[str, bytes, int], None], direct: bool = False) -> Any:
        """Undecoded samples: callback(key, payload, receive_time_us); ``direct`` as for subscribe."""

        def on_sample(sample: zenoh.Sample) -> None:
            k = str(sample.key_expr)
            if not concrete_key(k):
                self.count_rejection(k, WILDCARD_REFUSED)
                return
            try:
                callback(k, sample.payload.to_bytes(), now_us())
            except Exception:
                self.log.exception("raw callback for %s failed", sample.key_expr)

        sub = self.session.declare_subscriber(keyexpr, _handler(on_sample, direct))
        self._declared.append(sub)
        return sub

    # --- queries ------------------------------------------------------------------------

    def queryable(self, topic: Topic, handler: Callable[[Any], Message], workers: int = 1) -> Any:
        """Serve ``topic`` (request schema -> reply schema). ``handler`` may block (it runs on
        a worker thread, not on Zenoh's); a bad request is answered with an error reply."""
        keyexpr = self.key(topic)
        pending: queue.Queue[zenoh.Query] = queue.Queue(maxsize=64)

        def on_query(q: zenoh.Query) -> None:
            if str(q.key_expr) != keyexpr:  # e.g. uav/1/cmd/*: it would reach every command key at once
                self.count_rejection(str(q.key_expr), WILDCARD_REFUSED)
                q.reply_err(f"refused: a query must name {keyexpr} itself, not a wildcard".encode())
                q.drop()
                return
            try:
                pending.put_nowait(q)
            except queue.Full:
                q.reply_err(b"busy: too many queries pending")

        def worker() -> None:
            while not self.stop_event.is_set():
                try:
                    q = pending.get(timeout=0.2)
                except queue.Empty:
                    continue
                try:
                    payload = q.payload.to_bytes() if q.payload is not None else b""
                    try:
                        req = decode(topic.schema, payload)
                    except DecodeError as exc:
                        self.count_rejection(keyexpr, str(exc))
                        q.reply_err(f"bad request: {exc}".encode())
                        continue
                    reply = handler(req)
                    q.reply(keyexpr, encode(reply))
                except Exception as exc:
                    self.log.exception("query handler for %s failed", keyexpr)
                    try:
                        q.reply_err(f"handler failed: {exc}".encode())
                    except Exception:
                        pass
                finally:
                    q.drop()

        qbl = self.session.declare_queryable(keyexpr, on_query)
        self._declared.append(qbl)
        for i in range(workers):
            self.spawn(worker, name=f"query-{topic.name}-{i}")
        return qbl

    def query(self, topic: Topic, request: Message, timeout_s: float = 5.0) -> Any:
        """Send a request and return the decoded reply; QueryError when none usable came."""
        if topic.reply is None:
            raise TypeError(f"{topic.name} is not a query topic")
        request.pub_us = now_us()
        replies = self.session.get(self.key(topic), payload=encode(request), timeout=timeout_s)
        errors = []
        for r in replies:
            if r.ok is not None:
                try:
                    return decode(topic.reply, r.ok.payload.to_bytes())
                except DecodeError as exc:
                    errors.append(str(exc))
            else:
                errors.append(r.err.payload.to_bytes().decode(errors="replace"))
        if errors:
            raise QueryError(f"{self.key(topic)}: {'; '.join(errors)}")
        raise QueryError(f"{self.key(topic)}: no reply within {timeout_s:.1f} s (is the queryable running?)")

    # --- liveliness ---------------------------------------------------------------------

    def alive_services(self, vehicle: str | None = None, timeout_s: float = 1.0) -> set[str]:
        """Names of the services whose liveliness token is up for ``vehicle`` (default ours)."""
        v = self.vehicle if vehicle is None else vehicle
        names = set()
        for r in self.session.liveliness().get(keys.liveliness_pattern(v), timeout=timeout_s):
            if r.ok is not None and concrete_key(str(r.ok.key_expr)):
                names.add(str(r.ok.key_expr).rsplit("/", 1)[-1])
        return names

    def watch_liveliness(self, callback: Callable[[str, bool], None], vehicle: str | None = None) -> Any:
        """callback(service_name, alive) on every change, starting with those alive now."""
        v = self.vehicle if vehicle is None else vehicle

        def on_sample(sample: zenoh.Sample) -> None:
            k = str(sample.key_expr)
            if not concrete_key(k):  # a token on uav/1/alive/** would speak for every service
                self.count_rejection(k, WILDCARD_REFUSED)
                return
            callback(k.rsplit("/", 1)[-1], sample.kind == zenoh.SampleKind.PUT)

        sub = self.session.liveliness().declare_subscriber(keys.liveliness_pattern(v), on_sample, history=True)
        self._declared.append(sub)
        return sub
