"""The supervisor's view of the bus: robots seen, their services alive, latest telemetry.

Zenoh callbacks here only store what arrived (the newest payload wins, nothing queues), so a
slow HTTP or WebSocket client can never hold up a Zenoh thread, let alone the control loop.
Telemetry comes from the ``telemetry/*`` keys, which the sim and the controller publish at
<= 50 Hz beside their 1 kHz streams: the router never forwards the 1 kHz streams to us.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

import zenoh
from pydantic import BaseModel

from bioimp.runtime import bus
from bioimp.runtime.estop import engage_only, subscribe_engage
from schemas import keys
from schemas.codec import Rejected, decode
from schemas.messages import Ack, AdaptationState, EStop, EStopReport, JointState
from schemas.status import ControllerStatus, RobotStatus, SupervisorStatus
from services.supervisor.errors import Problem
from services.supervisor.store import Store

log = logging.getLogger("bioimp.supervisor.fleet")
M = TypeVar("M", bound=BaseModel)
MAX_ROBOTS = 32
"""Robots the supervisor keeps links for; ids come from the bus and from URLs, so cap them."""


class RawLatest(Generic[M]):
    """Newest raw payload of a stream; decoded lazily, once per new payload.

    Not a ``StatusLog(keep=1)``: that decodes every sample on Zenoh's thread, while this keeps
    the callback to a copy of the bytes and decodes only what an HTTP or WebSocket client reads
    (nothing while no dashboard is open); ``received`` tells the stream a new one came.
    """

    def __init__(self, model: type[M], rejects: bus.RejectCounter) -> None:
        self.model = model
        self.received = 0
        self._rejects = rejects
        self._payload: bytes | None = None
        self._decoded: tuple[bytes, M | None] | None = None

    def on_sample(self, sample: zenoh.Sample) -> None:
        self._payload = sample.payload.to_bytes()
        self.received += 1

    def value(self) -> M | None:
        payload = self._payload  # one read: the Zenoh thread may replace it meanwhile
        if payload is None:
            return None
        cached = self._decoded
        if cached is not None and cached[0] is payload:
            return cached[1]
        result = decode(self.model, payload)
        value: M | None = None
        if isinstance(result, Rejected):
            self._rejects.reject(result.reason, f"{self.model.__name__}: {result.detail}")
        else:
            value = result
        self._decoded = (payload, value)
        return value


@dataclass
class Latch:
    engaged: bool = False
    reason: str = ""
    source: str = ""
    since_ns: int | None = None


class RobotLink:
    """Everything the supervisor declares on the bus for one robot, owned by the node (links
    live as long as the supervisor: undeclared with it, in reverse)."""

    def __init__(
        self,
        node: bus.Node,
        robot: str,
        rejects: bus.RejectCounter,
        store: Store | None = None,
    ) -> None:
        self.robot = robot
        self.rejects = rejects
        self._store = store
        """Where the latch is kept (fsynced) at each change: it survives a kill -9."""
        self.joint_state: RawLatest[JointState] = RawLatest(JointState, rejects)
        self.adaptation: RawLatest[AdaptationState] = RawLatest(AdaptationState, rejects)
        self.write_lock = asyncio.Lock()
        """Serialises this robot's gains/limits writes and reconciliations."""
        self.last_write_ns = 0
        self.estops = 0
        """Times the latch went from released to engaged."""
        self.engagements = 0
        """Engaged messages seen (REST, samples, sets): a reset checks none came meanwhile."""
        saved = None if store is None else store.latch(robot)
        self._latch = Latch() if saved is None else Latch(*saved)
        self._latch_lock = threading.Lock()

        # The sources' <= 50 Hz views: the 1 kHz streams never leave the loop's path for us.
        node.raw_subscriber(keys.telemetry(robot, "joint_state"), self.joint_state.on_sample)
        node.raw_subscriber(keys.telemetry(robot, "adaptation"), self.adaptation.on_sample)
        self._controller = node.status_log(
            keys.status(robot, "controller"), ControllerStatus, rejects, keep=1
        )
        self._robot = node.status_log(keys.status(robot, "robot"), RobotStatus, rejects, keep=1)
        engage = subscribe_engage(node.session, robot, self._on_estop_sample, rejects)
        node.own(f"subscriber {keys.estop(robot)}", engage.undeclare)
        self.estop_publisher = node.publisher(keys.estop(robot), EStop, bus.SAFETY)
        self.status_publisher = node.publisher(
            keys.status(robot, "supervisor"), SupervisorStatus, bus.STATUS
        )
        node.serve(
            keys.estop(robot),
            EStop,
            self._estop_report,
            engage_only("supervisor", self._on_estop_set),
            rejects,
            side="supervisor",
        )
        node.token(keys.health(robot, "supervisor"))

    @property
    def controller_status(self) -> ControllerStatus | None:
        return self._controller.latest

    @property
    def robot_status(self) -> RobotStatus | None:
        return self._robot.latest

    # --- e-stop latch -----------------------------------------------------------------

    def latch(self) -> Latch:
        with self._latch_lock:
            return Latch(**vars(self._latch))

    def set_latch(self, engaged: bool, reason: str, source: str) -> None:
        with self._latch_lock:
            was = self._latch
            if engaged and not was.engaged:
                self.estops += 1
            if engaged:
                self.engagements += 1
            if engaged != was.engaged or engaged:
                since = was.since_ns if engaged and was.engaged else time.time_ns()
                self._latch = Latch(engaged, reason, source, since)
                if self._store is not None and self._latch != was:
                    self._store.set_latch(self.robot, engaged, reason, source, since)

    def _on_estop_sample(self, msg: EStop) -> None:
        self.set_latch(True, msg.reason, msg.source)

    def _on_estop_set(self, msg: EStop) -> Ack:
        self.set_latch(True, msg.reason, msg.source)
        return Ack(side="supervisor")

    def _estop_report(self) -> EStopReport:
        latch = self.latch()
        return EStopReport(
            side="supervisor", engaged=latch.engaged, reason=latch.reason, source=latch.source
        )


ServiceChange = Callable[[str, str, bool], None]
"""(robot, service, alive), called on the event loop."""
NewLink = Callable[[RobotLink], None]
"""Called on the event loop for each link as it is created."""


class Fleet:
    """The one owner of robot links: robots seen on the bus (from liveliness) and the link the
    supervisor keeps for each.

    Links are created on the event loop only (liveliness is handed over to it, routes run on
    it), so two creations never race and each link's reconciliation task starts on the loop.
    """

    def __init__(
        self,
        node: bus.Node,
        loop: asyncio.AbstractEventLoop,
        rejects: bus.RejectCounter,
        store: Store | None = None,
    ) -> None:
        self.node = node
        self.rejects = rejects
        self._store = store
        self.links: dict[str, RobotLink] = {}
        self.alive: dict[str, set[str]] = {}
        self._loop = loop
        self._on_service_change: ServiceChange = lambda _robot, _service, _alive: None
        self._on_new_link: NewLink = lambda _link: None
        # Runs after every link's undeclares: their Zenoh objects are freed here, with the
        # session still open, not at interpreter exit (where dropping them can hang for long).
        node.own("links", self.links.clear)

    def watch(self, on_service_change: ServiceChange, on_new_link: NewLink) -> None:
        """Follow the services' liveliness from now on, telling of changes and new links."""
        self._on_service_change = on_service_change
        self._on_new_link = on_new_link
        self.node.watch_liveliness(keys.all_health(), self._on_liveliness)

    def _on_liveliness(self, key: str, alive: bool) -> None:
        parsed = keys.parse_health(key)
        if parsed is not None:
            self._loop.call_soon_threadsafe(self._apply_liveliness, *parsed, alive)

    def _apply_liveliness(self, robot: str, service: str, alive: bool) -> None:
        try:
            keys.check_robot_id(robot)
        except ValueError:
            return
        services = self.alive.setdefault(robot, set())
        (services.add if alive else services.discard)(service)
        if service != "supervisor" and self.link(robot, create=True) is not None:
            self._on_service_change(robot, service, alive)

    def link(self, robot: str, *, create: bool = False) -> RobotLink | None:
        """The robot's link; ``create`` only on the event loop (routes that create are async)."""
        found = self.links.get(robot)
        if found is None and create and len(self.links) < MAX_ROBOTS:
            if not self._on_loop():
                raise RuntimeError(f"link {robot!r} must be created on the supervisor's loop")
            found = self.links[robot] = RobotLink(self.node, robot, self.rejects, self._store)
            self._on_new_link(found)
        return found

    def require(self, robot: str, *, create: bool = False) -> RobotLink:
        found = self.link(robot, create=create)
        if found is None:
            raise Problem(404, "not_found", f"robot {robot!r} has not been seen on the bus")
        return found

    def _on_loop(self) -> bool:
        try:
            return asyncio.get_running_loop() is self._loop
        except RuntimeError:  # no loop running in this thread
            return False

    def services(self, robot: str) -> dict[str, bool]:
        alive = self.alive.get(robot, set())
        return {name: name in alive for name in keys.SERVICES}

    def robots(self) -> list[str]:
        return sorted(set(self.links) | {r for r, s in self.alive.items() if s})
