"""The robot-side shell: every rule both robot sides must keep alike, around one ``Backend``.

Threads: Zenoh's receive threads (commands decoded, refusals counted, accepted ones handed to
``Backend.apply``; published e-stops to ``Backend.engage``), the query threads of
``Node.serve`` (limits, description, e-stop, e-stop reset) and one status thread (RobotStatus at 1 Hz, a
last one on exit). The backend serialises its own state: the shell holds no lock.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Protocol

import zenoh

from bioimp.runtime import bus
from bioimp.runtime.estop import latched_at_startup, serve_estop, subscribe_engage
from bioimp.runtime.rejects import RejectCounter
from bioimp.runtime.timing import AnsweredShare, AnswerLatency
from schemas import keys
from schemas.codec import Rejected, decode, describe, violations_of
from schemas.description import RobotDescription
from schemas.messages import (
    Ack,
    ErrorReply,
    EStop,
    EStopReport,
    JointCommand,
    LimitsReport,
    SafetyLimits,
)
from schemas.status import RobotBackend, RobotStatus

log = logging.getLogger("bioimp.robot_side")
STATUS_PERIOD_S = 1.0


class Backend(Protocol):
    """What only one robot side knows: its physics or its robot link."""

    @property
    def backend(self) -> RobotBackend:
        """RobotStatus.backend, and the name of the side's reject counter."""
        ...

    def apply(self, command: JointCommand) -> str | None:
        """Take a valid command (from a Zenoh thread): None if taken, else the refusal's
        counter label (it answers no state it may apply, the e-stop is latched, ...)."""
        ...

    def engage(self, reason: str, source: str) -> None:
        """Latch the e-stop: ``estop`` mode, no command applied until a reset."""
        ...

    def reset(self, source: str) -> ErrorReply | None:
        """Unlatch into ``safe`` (torque again only on fresh commands); an ErrorReply if the
        robot refuses (its own stop button still pressed)."""
        ...

    def estop(self) -> tuple[bool, str, str]:
        """(engaged, reason, source) of the latch."""
        ...

    def limits_in_force(self) -> SafetyLimits: ...

    def description(self) -> RobotDescription:
        """The arm this side runs (``bioimp/{robot}/description``); the same object for the
        whole run."""
        ...

    def set_limits(self, limits: SafetyLimits) -> int:
        """Put ``limits`` in force; the first state seq handled under them."""
        ...

    def status(self, final: bool) -> dict[str, Any]:
        """This side's RobotStatus fields: ``mode``, ``clock``, ``steps``, ``missed_commands``,
        the counters and its extras (``final``: the last one, on exit)."""
        ...


def command_label(rejected: Rejected) -> str:
    """The counter label of a refused JointCommand, from the rules it broke."""
    if rejected.reason != "validation":
        return rejected.reason
    broken = rejected.violations
    if any(v.type == "finite_number" for v in broken):
        return "non_finite"
    if any(v.field == "mode" for v in broken):
        return "wrong_mode"
    if any(v.field == "effort" and v.type in ("too_short", "too_long") for v in broken):
        return "wrong_length"
    return "validation"


class CommandWatchdog:
    """No command applied for longer than a timeout trips torque mode into safe. The clock is
    the caller's (ns of a monotonic clock, or control periods): ``fed`` and ``expired`` agree."""

    def __init__(self) -> None:
        self.last = 0
        self.trips = 0

    def fed(self, now: int) -> None:
        self.last = now

    def expired(self, now: int, timeout: float) -> bool:
        """Call only in torque mode: True (and one trip counted) once ``timeout`` has passed."""
        if now - self.last > timeout:
            self.trips += 1
            return True
        return False


class RobotShell:
    """The contract's robot side on ``node`` for ``robot``, around ``backend``.

    ``fine_labels``: count a refused command by the rule it broke (``command_label``) rather
    than by the decoder's reason alone.
    """

    def __init__(
        self, node: bus.Node, robot: str, backend: Backend, *, fine_labels: bool = True
    ) -> None:
        self.node = node
        self.robot = robot
        self.backend = backend
        self.rejects = RejectCounter(backend.backend)
        self.answers = AnswerLatency()
        """The backend records each state it publishes; the shell each command answering one."""
        self._answered = AnsweredShare()
        self._fine_labels = fine_labels
        self._status_pub = node.publisher(keys.status(robot, "robot"), RobotStatus, bus.STATUS)
        self._closing = threading.Event()
        self._token: zenoh.LivelinessToken | None = None
        self._n: int | None = None
        """The robot's joint count, once its description is known (it never changes)."""

    def start(self) -> None:
        """Latch an e-stop some side reports engaged (asked before anything is taken), then
        take commands and e-stops and serve limits and e-stop."""
        node, robot, rejects = self.node, self.robot, self.rejects
        if (latched := latched_at_startup(node.session, robot)) is not None:
            self.backend.engage(latched.reason, latched.source)
        node.raw_subscriber(keys.joint_command(robot), self._on_command)
        engage = subscribe_engage(node.session, robot, self._on_estop, rejects)
        node.own(f"subscriber {keys.estop(robot)}", engage.undeclare)
        node.serve(keys.limits(robot), SafetyLimits, self._get_limits, self._set_limits, rejects,
                   "robot")  # fmt: skip
        node.serve(keys.description(robot), RobotDescription, self.backend.description,
                   self._set_description, rejects, "robot")  # fmt: skip
        for key, stop_serving in zip(
            (keys.estop(robot), keys.estop_reset(robot)),
            serve_estop(node.session, robot, self._get_estop, self._set_estop, rejects, "robot"),
            strict=True,
        ):
            node.own(f"queryable {key}", stop_serving)

    def publish_status(self) -> None:
        """Publish RobotStatus at 1 Hz from a thread of its own, and a last one on exit."""
        thread = threading.Thread(target=self._status_loop, name="robot-status", daemon=True)
        thread.start()
        self.node.own("status thread", lambda: self._stop_status(thread))

    def ready(self) -> None:
        """Declare health/robot: this side is serving the robot's state (once)."""
        if self._token is None:
            self._token = self.node.token(keys.health(self.robot, "robot"))

    # --- inputs (Zenoh threads) ---------------------------------------------------------

    def _on_command(self, sample: zenoh.Sample) -> None:
        arrived_ns = time.time_ns()
        command = decode(JointCommand, sample.payload.to_bytes(), str(sample.encoding))
        if isinstance(command, Rejected):
            label = command_label(command) if self._fine_labels else command.reason
            self.rejects.reject(label, f"{sample.key_expr}: {command.detail}")
            return
        n = self._n or self._joints()
        if len(command.effort) != n:  # n None: no description yet, nothing can fit
            detail = f"{len(command.effort)} efforts for {n} joints (state {command.state_seq})"
            self.rejects.reject("wrong_length" if n else "no_description", detail)
            return
        try:
            refused = self.backend.apply(command)
        except Exception:  # a backend bug must not kill Zenoh's thread
            self.rejects.reject("handler_error", str(sample.key_expr))
            log.exception("applying a command failed")
            return
        if refused is None:
            self.answers.answered(command.state_seq, arrived_ns)
        else:
            self.rejects.reject(refused, f"command for state {command.state_seq}")

    def _on_estop(self, message: EStop) -> None:
        self.backend.engage(message.reason, message.source)

    def _get_estop(self) -> EStopReport:
        engaged, reason, source = self.backend.estop()
        return EStopReport(side="robot", engaged=engaged, reason=reason, source=source)

    def _set_estop(self, message: EStop) -> Ack | ErrorReply:
        if message.engaged:
            self.backend.engage(message.reason, message.source)
            return Ack(side="robot")
        return self.backend.reset(message.source) or Ack(side="robot")

    def _get_limits(self) -> LimitsReport:
        return LimitsReport(side="robot", limits=self.backend.limits_in_force())

    def _set_description(self, _: RobotDescription) -> ErrorReply:
        self.rejects.reject("read_only", keys.description(self.robot))
        return ErrorReply(
            error="refused", detail="the description is the robot's own: get only", side="robot"
        )

    def _joints(self) -> int | None:
        """The description's n (None: the backend has none yet, e.g. ROS has not served it)."""
        try:
            self._n = self.backend.description().n
        except RuntimeError:
            return None
        return self._n

    def _set_limits(self, limits: SafetyLimits) -> Ack | ErrorReply:
        try:
            refused = self.backend.description().check_limits(limits)
        except RuntimeError as exc:  # no description yet: nothing to check the caps against
            return ErrorReply(error="refused", detail=str(exc)[:4000], side="robot")
        if refused is not None:
            self.rejects.reject("validation", describe(refused))
            return ErrorReply(
                error="validation",
                detail=describe(refused),
                side="robot",
                violations=list(violations_of(refused)),
            )
        applied = self.backend.set_limits(limits)
        log.info("limits revision %d in force from state %d", limits.revision, applied)
        return Ack(side="robot", revision=limits.revision, applied_at_state_seq=applied)

    # --- status ---------------------------------------------------------------------------

    def status(self, final: bool = False) -> RobotStatus:
        fields = self.backend.status(final)
        return RobotStatus(
            seq=self._status_pub.next_seq(),
            stamp_ns=time.time_ns(),
            backend=self.backend.backend,
            answered_pct=self._answered.update(fields["steps"], fields["missed_commands"]),
            command_latency=self.answers.window.summary(),
            command_latency_histogram=self.answers.histogram.tolist(),
            rejected=self.rejects.snapshot(),
            estop_engaged=fields["mode"] == "estop",
            **fields,
        )

    def _status_loop(self) -> None:
        while not self._closing.wait(STATUS_PERIOD_S):
            try:
                self._status_pub.put(self.status())
            except Exception:
                log.exception("status publish failed")

    def _stop_status(self, thread: threading.Thread) -> None:
        self._closing.set()
        thread.join(timeout=2.0)
        self._status_pub.put(self.status(final=True))
