"""The one Zenoh helper every service uses: config, typed publish/subscribe/query, liveliness.

Zenoh callbacks run on Zenoh's own threads. Everything here keeps them short: decode, count,
hand over. Queries are served from a dedicated thread so a handler may wait for the control
loop without stalling Zenoh's receive path.
"""

from __future__ import annotations

import contextlib
import ipaddress
import json
import logging
import queue
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import Generic, TypeVar

import zenoh
from pydantic import BaseModel

from bioimp.runtime.rejects import RejectCounter
from bioimp.runtime.settings import ServiceSettings
from schemas.codec import Rejected, decode, encode, encoding_of
from schemas.messages import ErrorReply, Message

log = logging.getLogger("bioimp.runtime.bus")
M = TypeVar("M", bound=BaseModel)
S = TypeVar("S", bound=Message)
T = TypeVar("T")


# --- configuration -----------------------------------------------------------------------


def make_config(
    settings: ServiceSettings,
    *,
    mode: str | None = None,
    extra: Mapping[str, str] | None = None,
) -> zenoh.Config:
    """A Zenoh config from settings: file first, then mode/endpoints; multicast scouting off.

    With a config file, its endpoints stand unless --connect / --listen (or their BIOIMP_*
    variables) were given: a default must not override what the file says. Without a file,
    scouting is off because every deployment names its router explicitly; discovery by
    multicast would make tests and multi-host setups depend on the network they happen to be on.
    """
    from_file = settings.zenoh_config is not None
    config = zenoh.Config.from_file(str(settings.zenoh_config)) if from_file else zenoh.Config()
    mode = mode or settings.mode
    config.insert_json5("mode", json.dumps(mode))
    given = settings.model_fields_set
    if settings.connect and mode != "router" and (not from_file or "connect" in given):
        config.insert_json5("connect/endpoints", json.dumps(settings.connect))
    if settings.listen and (not from_file or "listen" in given):
        config.insert_json5("listen/endpoints", json.dumps(settings.listen))
    if not from_file:
        config.insert_json5("scouting/multicast/enabled", "false")
    # Reconnect quickly after a router restart (defaults back off to several seconds).
    config.insert_json5(
        "connect/retry", "{period_init_ms: 100, period_max_ms: 500, period_increase_factor: 2}"
    )
    for path, value in (extra or {}).items():  # JSON5 values by config path, e.g. downsampling
        config.insert_json5(path, value)
    return config


def listen_endpoints(config: zenoh.Config, mode: str) -> list[str]:
    """The endpoints a config listens on in ``mode`` (a list, or a per-mode mapping)."""
    endpoints = json.loads(config.get_json("listen/endpoints"))
    if isinstance(endpoints, dict):
        endpoints = endpoints.get(mode, [])
    return [str(e) for e in endpoints]


def plain_beyond_loopback(endpoints: list[str]) -> list[str]:
    """The ``tcp/`` endpoints that are not on loopback: the bus is open to whoever reaches them."""
    plain = []
    for endpoint in endpoints:
        if not endpoint.startswith("tcp/"):
            continue
        host = endpoint.removeprefix("tcp/").rsplit(":", 1)[0].strip("[]")
        try:
            loopback = ipaddress.ip_address(host).is_loopback
        except ValueError:
            loopback = host == "localhost"
        if not loopback:
            plain.append(endpoint)
    return plain


def open_session(
    settings: ServiceSettings,
    *,
    stop: threading.Event | None = None,
    wait_s: float = 30.0,
    mode: str | None = None,
    extra: Mapping[str, str] | None = None,
) -> zenoh.Session:
    """Open a session, waiting up to ``wait_s`` for the router to come up. Use with ``with``."""
    if plain := plain_beyond_loopback([*settings.connect, *settings.listen]):
        log.warning(
            "plain TCP to %s: anyone who can reach it can command the robot; use tls/ "
            "(bioimp certs, docs/deploy.md) on any network you do not fully control",
            ", ".join(plain),
        )
    deadline = time.monotonic() + wait_s
    delay = 0.1
    warned = False
    while True:
        try:
            return zenoh.open(make_config(settings, mode=mode, extra=extra))
        except zenoh.ZError as exc:
            if time.monotonic() + delay > deadline or (stop is not None and stop.is_set()):
                raise ConnectionError(
                    f"cannot reach a Zenoh router at {settings.connect}: {exc}. "
                    "Start one with `bioimp router` or pass --connect ENDPOINT."
                ) from exc
            if not warned:
                log.warning("waiting for a Zenoh router at %s ...", ", ".join(settings.connect))
                warned = True
            if stop is not None:
                stop.wait(delay)
            else:
                time.sleep(delay)
            delay = min(delay * 2, 1.0)


# --- quality of service ------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class QoS:
    priority: zenoh.Priority
    congestion: zenoh.CongestionControl
    express: bool


CONTROL = QoS(zenoh.Priority.REAL_TIME, zenoh.CongestionControl.DROP, express=True)
"""State and commands: a late sample is worthless, so drop rather than queue, never batch."""
SAFETY = QoS(zenoh.Priority.REAL_TIME, zenoh.CongestionControl.BLOCK, express=True)
"""E-stop: must never be dropped, even under congestion."""
TELEMETRY = QoS(zenoh.Priority.DATA, zenoh.CongestionControl.DROP, express=False)
"""Adaptation, scenario: for plots and records; batching is fine, losing one under load too."""
STATUS = QoS(zenoh.Priority.DATA_LOW, zenoh.CongestionControl.DROP, express=False)
"""1 Hz status: the lowest priority so it never delays the loop."""


# --- publish -----------------------------------------------------------------------------


class Publisher(Generic[S]):
    """A typed publisher declared once; ``next_seq()`` numbers its messages.

    ``matched`` (with ``track_matching``) says whether any subscriber matches the key now,
    kept by Zenoh's matching listener, so a 1 kHz publisher can skip building messages that
    nobody receives at the cost of reading a bool (asking Zenoh each time costs ~3 us).
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        model: type[S],
        qos: QoS,
        *,
        track_matching: bool = False,
    ) -> None:
        self.key = key
        self.model = model
        self._seq = -1
        self._pub = session.declare_publisher(
            key,
            encoding=zenoh.Encoding(encoding_of(model)),
            priority=qos.priority,
            congestion_control=qos.congestion,
            express=qos.express,
        )
        self.matched = True
        self._matching: zenoh.MatchingListener[None] | None = None
        if track_matching:
            self._matching = self._pub.declare_matching_listener(self._on_matching)
            status: object = self._pub.matching_status  # a MatchingStatus (the stub says bool)
            self.matched = bool(getattr(status, "matching", status))

    def _on_matching(self, status: zenoh.MatchingStatus) -> None:
        self.matched = status.matching

    def next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def put(self, message: S) -> None:
        self._pub.put(encode(message))

    def put_raw(self, payload: bytes) -> None:
        self._pub.put(payload)

    def undeclare(self) -> None:
        if self._matching is not None:
            self._matching.undeclare()
        self._pub.undeclare()


# --- subscribe ---------------------------------------------------------------------------


def subscribe(
    session: zenoh.Session,
    key: str,
    model: type[M],
    on_message: Callable[[M, zenoh.Sample], None],
    rejects: RejectCounter,
) -> zenoh.Subscriber:
    """Decode every sample into ``model``; bad payloads are counted, the handler never sees them."""

    def callback(sample: zenoh.Sample) -> None:
        result = decode(model, sample.payload.to_bytes(), str(sample.encoding))
        if isinstance(result, Rejected):
            rejects.reject(result.reason, f"{sample.key_expr}: {result.detail}")
            return
        try:
            on_message(result, sample)
        except Exception:  # a handler bug must not kill Zenoh's thread
            rejects.reject("handler_error", f"{sample.key_expr}")
            log.exception("handler for %s failed", key)

    return session.declare_subscriber(key, callback)


class Latest(Generic[T]):
    """A one-slot mailbox: the newest value wins, so no queue builds behind a slow consumer.

    Holds any value (the controller also hands over ``Rejected`` so it can count them in order).
    """

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._value: T | None = None
        self._fresh = False
        self._woken = False
        self.overwritten = 0

    def put(self, value: T) -> T | None:
        """Hand over ``value``; returns the value it replaced if that was never taken."""
        with self._cond:
            replaced = self._value if self._fresh else None
            if self._fresh:
                self.overwritten += 1
            self._value = value
            self._fresh = True
            self._cond.notify()
        return replaced

    def take(self, timeout: float | None = None) -> T | None:
        """Wait for a value not taken yet; None on timeout or after ``wake()``."""
        with self._cond:
            self._cond.wait_for(lambda: self._fresh or self._woken, timeout)
            self._woken = False
            if not self._fresh:
                return None
            self._fresh = False
            return self._value

    def wake(self) -> None:
        """Release a waiting ``take`` (used on shutdown and e-stop)."""
        with self._cond:
            self._woken = True
            self._cond.notify_all()


# --- queries -----------------------------------------------------------------------------


def _reply_err(query: zenoh.Query, error: ErrorReply) -> None:
    query.reply_err(encode(error), encoding=zenoh.Encoding(encoding_of(ErrorReply)))


def serve(
    session: zenoh.Session,
    key: str,
    request_model: type[M],
    on_get: Callable[[], BaseModel],
    on_set: Callable[[M], BaseModel | ErrorReply],
    rejects: RejectCounter,
    side: str | None = None,
) -> Callable[[], None]:
    """Answer get (no payload) and set (payload = ``request_model``) queries on ``key``.

    Handlers run on a thread of their own, one query at a time, so they may block briefly
    (e.g. wait for the control loop to apply a change). Returns a function that stops serving.
    """
    pending: queue.Queue[zenoh.Query | None] = queue.Queue(maxsize=64)

    def enqueue(q: zenoh.Query) -> None:
        try:
            pending.put_nowait(q)
        except queue.Full:
            _reply_err(q, ErrorReply(error="refused", detail="busy: too many queries", side=side))  # type: ignore[arg-type]

    queryable = session.declare_queryable(key, enqueue)

    def answer(query: zenoh.Query) -> None:
        payload = query.payload
        if payload is None:
            result: BaseModel | ErrorReply = on_get()
        else:
            decoded = decode(request_model, payload.to_bytes())
            if isinstance(decoded, Rejected):
                rejects.reject(decoded.reason, f"{key}: {decoded.detail}")
                code = "validation" if decoded.reason == "validation" else "malformed"
                result = ErrorReply(
                    error=code,
                    detail=decoded.detail[:4000],
                    side=side,  # type: ignore[arg-type]
                    violations=list(decoded.violations),
                )
            else:
                result = on_set(decoded)
        if isinstance(result, ErrorReply):
            _reply_err(query, result)
        else:
            query.reply(key, encode(result), encoding=zenoh.Encoding(encoding_of(type(result))))

    def loop() -> None:
        while (query := pending.get()) is not None:
            try:
                answer(query)
            except Exception as exc:
                log.exception("query on %s failed", key)
                with contextlib.suppress(Exception):  # the querier may be gone already
                    _reply_err(
                        query, ErrorReply(error="internal", detail=str(exc)[:4000], side=side)
                    )  # type: ignore[arg-type]
            finally:
                query.drop()

    thread = threading.Thread(target=loop, name=f"serve:{key}", daemon=True)
    thread.start()

    def stop() -> None:
        queryable.undeclare()
        pending.put(None)
        thread.join(timeout=1.0)

    return stop


@dataclass(frozen=True, slots=True)
class QueryReply(Generic[M]):
    """One reply to a query: ``value`` on success, ``error`` on a refusal or a bad reply."""

    value: M | None
    error: ErrorReply | None
    key: str


def query(
    session: zenoh.Session,
    key: str,
    reply_model: type[M],
    payload: BaseModel | None = None,
    timeout: float = 1.0,
) -> list[QueryReply[M]]:
    """Send a get (or a set, with ``payload``) and collect every reply within ``timeout``."""
    replies: Iterator[zenoh.Reply] = session.get(
        key,
        payload=None if payload is None else encode(payload),
        encoding=None if payload is None else zenoh.Encoding(encoding_of(type(payload))),
        timeout=timeout,
        target=zenoh.QueryTarget.ALL,
        consolidation=zenoh.ConsolidationMode.NONE,
    )
    out: list[QueryReply[M]] = []
    for reply in replies:
        if reply.ok is not None:
            sample = reply.ok
            value = decode(reply_model, sample.payload.to_bytes())
            if isinstance(value, Rejected):
                err = ErrorReply(error="malformed", detail=f"bad reply: {value.detail}"[:4000])
                out.append(QueryReply(None, err, str(sample.key_expr)))
            else:
                out.append(QueryReply(value, None, str(sample.key_expr)))
        else:
            raw = reply.err.payload.to_bytes() if reply.err is not None else b""
            err_value = decode(ErrorReply, raw)
            if isinstance(err_value, Rejected):
                err_value = ErrorReply(error="internal", detail=raw.decode(errors="replace")[:4000])
            out.append(QueryReply(None, err_value, key))
    return out


# --- liveliness --------------------------------------------------------------------------


def declare_token(session: zenoh.Session, key: str) -> zenoh.LivelinessToken:
    return session.liveliness().declare_token(key)


def alive(session: zenoh.Session, key_expr: str, timeout: float = 1.0) -> list[str]:
    """Keys of the liveliness tokens currently declared under ``key_expr``."""
    return sorted(
        str(reply.ok.key_expr)
        for reply in session.liveliness().get(key_expr, timeout=timeout)
        if reply.ok is not None
    )


def watch_liveliness(
    session: zenoh.Session, key_expr: str, on_change: Callable[[str, bool], None]
) -> zenoh.Subscriber:
    """Call ``on_change(key, alive)`` for tokens appearing (with history) and disappearing."""

    def callback(sample: zenoh.Sample) -> None:
        try:
            on_change(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
        except Exception:
            log.exception("liveliness handler for %s failed", key_expr)

    return session.liveliness().declare_subscriber(key_expr, callback, history=True)


# --- a node: one session that owns its declarations ---------------------------------------


class Node:
    """One session and everything declared on it, undeclared in reverse order on exit.

    ``with Node.open(settings, stop=stop) as node:`` then ``node.publisher(...)``,
    ``node.subscriber(...)``, ``node.serve(...)``, ``node.token(...)``: each declaration is
    registered as it is made, so leaving the block (normally or by an exception) stops serving,
    undeclares subscribers and tokens and closes the session, last declared first. ``own`` adds
    any other cleanup (a thread to join) to the same stack.
    """

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self._cleanups: list[tuple[str, Callable[[], object]]] = []

    @classmethod
    def open(
        cls,
        settings: ServiceSettings,
        *,
        stop: threading.Event | None = None,
        wait_s: float = 30.0,
        mode: str | None = None,
        extra: Mapping[str, str] | None = None,
    ) -> Node:
        return cls(open_session(settings, stop=stop, wait_s=wait_s, mode=mode, extra=extra))

    def __enter__(self) -> Node:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def own(self, what: str, cleanup: Callable[[], object]) -> None:
        """Run ``cleanup`` when the node closes (before anything declared earlier)."""
        self._cleanups.append((what, cleanup))

    def publisher(
        self, key: str, model: type[S], qos: QoS, *, track_matching: bool = False
    ) -> Publisher[S]:
        pub = Publisher(self.session, key, model, qos, track_matching=track_matching)
        self.own(f"publisher {key}", pub.undeclare)
        return pub

    def subscriber(
        self,
        key: str,
        model: type[S],
        handler: Callable[[S, zenoh.Sample], None],
        rejects: RejectCounter,
    ) -> zenoh.Subscriber:
        """A typed subscriber (``subscribe``): ``handler(message, sample)`` for valid ones."""
        sub = subscribe(self.session, key, model, handler, rejects)
        self.own(f"subscriber {key}", sub.undeclare)
        return sub

    def raw_subscriber(
        self, key: str, callback: Callable[[zenoh.Sample], None]
    ) -> zenoh.Subscriber:
        """A subscriber that decodes on its own (the 1 kHz paths hand raw samples over)."""
        sub = self.session.declare_subscriber(key, callback)
        self.own(f"subscriber {key}", sub.undeclare)
        return sub

    def serve(
        self,
        key: str,
        request_model: type[M],
        on_get: Callable[[], BaseModel],
        on_set: Callable[[M], BaseModel | ErrorReply],
        rejects: RejectCounter,
        side: str | None = None,
    ) -> None:
        self.own(
            f"queryable {key}",
            serve(self.session, key, request_model, on_get, on_set, rejects, side),
        )

    def token(self, key: str) -> zenoh.LivelinessToken:
        token = declare_token(self.session, key)
        self.own(f"token {key}", token.undeclare)
        return token

    def watch_liveliness(self, key_expr: str, on_change: Callable[[str, bool], None]) -> None:
        sub = watch_liveliness(self.session, key_expr, on_change)
        self.own(f"liveliness {key_expr}", sub.undeclare)

    def status_log(
        self, key: str, model: type[S], rejects: RejectCounter, *, keep: int | None = None
    ) -> StatusLog[S]:
        status = StatusLog(self.session, key, model, rejects, keep=keep)
        self.own(f"subscriber {key}", status.undeclare)
        return status

    def close(self) -> None:
        """Undeclare in reverse, then close the session; a failing cleanup does not stop the rest."""
        while self._cleanups:
            what, cleanup = self._cleanups.pop()
            try:
                cleanup()
            except Exception:
                log.exception("closing %s failed", what)
        with contextlib.suppress(Exception):
            self.session.close()


# --- statuses (and any other stream) kept in a field ----------------------------------------


class StatusLog(Generic[S]):
    """Every valid message on ``key`` kept in arrival order (the last ``keep`` with ``keep``),
    for whoever reads statuses after the fact or waits for one: experiments, soak, benchmarks,
    tests. ``latest`` is the newest; ``wait(predicate, timeout_s)`` blocks until one matches.

    No lock anywhere: appending to (and trimming) a list is atomic under the GIL, and a lock
    shared with a Zenoh callback deadlocked the fault tests' observer (a garbage collection
    ran Zenoh finalizers, which wait for callbacks, on a thread holding it). ``wait`` polls.
    """

    POLL_S = 0.01
    """How often ``wait`` looks again: statuses come at 1 Hz."""

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        model: type[S],
        rejects: RejectCounter,
        *,
        keep: int | None = None,
    ) -> None:
        self.key = key
        self._messages: list[S] = []
        self._keep = keep
        self._sub = subscribe(session, key, model, self._on_message, rejects)

    def _on_message(self, message: S, _sample: zenoh.Sample) -> None:
        self._messages.append(message)
        if self._keep is not None and len(self._messages) > self._keep:
            del self._messages[: len(self._messages) - self._keep]

    @property
    def latest(self) -> S | None:
        messages = self._messages
        return messages[-1] if messages else None

    def all(self) -> list[S]:
        return list(self._messages)

    def since(self, stamp_ns: int) -> list[S]:
        """The messages stamped at or after ``stamp_ns`` (wall clock, ns), in arrival order."""
        return [m for m in self.all() if m.stamp_ns >= stamp_ns]

    def __len__(self) -> int:
        return len(self._messages)

    def wait(self, predicate: Callable[[S], bool], timeout_s: float) -> S | None:
        """The first message (already kept or arriving within ``timeout_s``) that matches."""
        deadline = time.monotonic() + timeout_s
        pause = threading.Event()
        tried: dict[int, S] = {}  # by id; holding them keeps their ids from being reused
        while True:
            for message in self.all():
                if id(message) not in tried:
                    if predicate(message):
                        return message
                    tried[id(message)] = message
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            pause.wait(min(left, self.POLL_S))

    def undeclare(self) -> None:
        self._sub.undeclare()
