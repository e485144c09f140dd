"""bioimp's adaptation in ROS 2 terms, on the gateway node (docs/ros2.md, "Gains and telemetry").

- Telemetry: the controller's AdaptationState, as its telemetry key serves it (every n-th tick,
  <= TELEMETRY_HZ = 50 Hz: nothing more leaves the 1 kHz loop for ROS), becomes two
  sensor_msgs/JointState topics by joint name, so rqt_plot and PlotJuggler plot them per joint:
  ``~/impedance`` (position: stiffness K, Nm/rad; velocity: damping D, Nm s/rad; effort:
  feedforward u, Nm: the gain on each term of tau = K e + D e_dot + u) and ``~/tracking``
  (position: error e, rad; velocity: e_dot, rad/s; effort: the commanded torque tau, Nm).
- Gains: every field of the controller's Gains but the tank as a parameter ``gains.<field>``
  (``gains.q_desired`` [] = latch the posture at activation; ``gains.revision`` read-only). A
  set (``ros2 param set``, SetParameters) is merged into the controller's current gains,
  validated by the Gains model and sent to the controller's gains queryable with the revision
  read (an optimistic lock); the parameter takes the value only on the controller's ack, and a
  refusal is the SetParametersResult's reason, written from the refusal's fields (never parsed).
  The parameters follow the controller's gains (a supervisor's change, a restart) within
  ``SYNC_PERIOD_S``.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Sequence
from typing import Any, Final

import zenoh
from pydantic import ValidationError
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState as RosJointState

from bioimp.runtime import bus
from bioimp.runtime.rejects import RejectCounter
from schemas import keys
from schemas.codec import Violation, violations_of
from schemas.messages import Ack, AdaptationState, ErrorReply, Gains

log = logging.getLogger("bioimp.ros2_gateway")

SCALARS: Final = ("pi", "delta", "a", "b", "smoothing_s")
VECTORS: Final = ("alpha", "beta", "eta", "k_min", "k_max", "q_desired", "qd_desired")
PREFIX: Final = "gains."
REVISION: Final = "gains.revision"
SYNC_PERIOD_S = 1.0
"""How often the parameters are compared with the controller's gains (one small query)."""
QUERY_TIMEOUT_S = 0.5
"""The mirror's get of the controller's gains: it bounds the gateway's exit (a set waits up to
ACK_TIMEOUT_S for the same get)."""
ACK_TIMEOUT_S = 3.0
"""A set waits this long for the controller's ack (it acks once its loop took the change)."""


def violations_text(violations: Sequence[Violation]) -> str:
    """``gains.k_min.3 (value_error): ...; ...``: each broken rule from its fields."""
    return "; ".join(f"{PREFIX}{v.field} ({v.type}): {v.message}" for v in violations)


def refusal_text(error: ErrorReply) -> str:
    """A side's refusal as a parameter failure reason, from its fields."""
    where = f" at {PREFIX}{error.field}" if error.field else ""
    rules = f": {violations_text(error.violations)}" if error.violations else ""
    return f"{error.side or 'bus'} refused ({error.error}){where}: {error.detail}{rules}"[:4000]


def as_parameters(gains: Gains) -> list[Parameter[Any]]:
    params: list[Parameter[Any]] = [
        Parameter(PREFIX + f, value=float(getattr(gains, f))) for f in SCALARS
    ]
    for f in VECTORS:
        value = getattr(gains, f)
        params.append(
            Parameter(PREFIX + f, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in value or ()])
        )
    params.append(Parameter(REVISION, value=gains.revision))
    return params


class GainsParameters:
    """The gains as parameters of ``node``, each set acked by the controller on ``session``."""

    def __init__(
        self, node: Node, session: zenoh.Session, robot: str, rejects: RejectCounter
    ) -> None:
        self.node, self.session, self.key = node, session, keys.gains(robot)
        self.rejects = rejects
        """Counts each refused set as ``gains_parameter`` (the gateway's RobotStatus.rejected)."""
        self._lock = threading.Lock()
        """One set or sync at a time: a sync cannot overwrite a set on its way."""
        self._mirroring = threading.local()
        """Set on the sync thread while it mirrors the controller's gains (no ack needed)."""
        self._stop = threading.Event()
        for f in SCALARS:
            node.declare_parameter(PREFIX + f, Parameter.Type.DOUBLE, ParameterDescriptor(
                description=Gains.model_fields[f].description or ""))  # fmt: skip
        for f in VECTORS:
            node.declare_parameter(PREFIX + f, Parameter.Type.DOUBLE_ARRAY, ParameterDescriptor(
                description=Gains.model_fields[f].description or ""))  # fmt: skip
        # Refused by _on_set, not read_only: the mirror must set it, and rclpy would refuse it too.
        node.declare_parameter(REVISION, Parameter.Type.INTEGER, ParameterDescriptor(
            description="Revision of the controller's gains shown (read-only)."))  # fmt: skip
        node.add_on_set_parameters_callback(self._on_set)
        self._thread = threading.Thread(target=self._sync_loop, name="ros2-gains", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=QUERY_TIMEOUT_S + 0.2)

    def _current(self, timeout_s: float = QUERY_TIMEOUT_S) -> Gains | None:
        replies = bus.query(self.session, self.key, Gains, timeout=timeout_s)
        return next((r.value for r in replies if r.value is not None), None)

    # --- the controller's gains -> the parameters (the sync thread) -----------------------

    def _sync_loop(self) -> None:
        while True:
            try:
                self.sync()
            except Exception:  # a bus hiccup must not end the mirror
                log.exception("gains parameters: sync failed")
            if self._stop.wait(SYNC_PERIOD_S):
                return

    def sync(self) -> Gains | None:
        """Mirror the controller's gains into the parameters (if they differ); the gains."""
        with self._lock:
            gains = self._current()
            if gains is None or self._stop.is_set():  # closing: the node may be going
                return None
            wanted = as_parameters(gains)
            changed = [p for p in wanted if self._differs(p)]
            if changed:
                self._mirroring.on = True
                try:
                    self.node.set_parameters(changed)
                finally:
                    self._mirroring.on = False
            return gains

    def _differs(self, wanted: Parameter[Any]) -> bool:
        have = self.node.get_parameter_or(wanted.name)  # NOT_SET until the first sync
        if have.type_ != wanted.type_:
            return True
        value = have.value
        return (list(value) if wanted.type_ == Parameter.Type.DOUBLE_ARRAY else value) != (
            wanted.value
        )

    # --- a set from ROS (the node's executor thread) ---------------------------------------

    def _on_set(self, params: list[Parameter[Any]]) -> SetParametersResult:
        mine = [p for p in params if p.name.startswith(PREFIX)]
        if not mine or getattr(self._mirroring, "on", False):
            return SetParametersResult(successful=True)
        if any(p.name == REVISION for p in mine):
            reason: str | None = f"{REVISION} is the controller's (read-only): nothing changed"
        else:
            with self._lock:
                reason = self._apply(mine)
        if reason is not None:
            self.rejects.reject("gains_parameter", reason)
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _apply(self, params: list[Parameter[Any]]) -> str | None:
        """Send the gains with ``params`` changed; None when the controller acked them."""
        current = self._current(ACK_TIMEOUT_S)  # a set may wait; the mirror's exit may not
        if current is None:
            return f"no controller answered on {self.key}: nothing changed"
        data = current.model_dump()
        for p in params:
            field = p.name.removeprefix(PREFIX)
            value = p.value
            if p.type_ == Parameter.Type.DOUBLE_ARRAY:
                value = list(value)
                if field == "q_desired" and not value:
                    value = None  # [] = latch the posture at activation
            data[field] = value
        data.update(revision=current.revision, expected_revision=current.revision)
        try:
            target = Gains.model_validate(data)
        except ValidationError as exc:
            return f"invalid gains: {violations_text(violations_of(exc))}"[:4000]
        acked: Ack | None = None
        refusal: ErrorReply | None = None
        for reply in bus.query(self.session, self.key, Ack, payload=target, timeout=ACK_TIMEOUT_S):
            if reply.value is not None and reply.value.side == "controller":
                acked = reply.value
            elif reply.error is not None:
                refusal = reply.error
        if acked is not None:
            log.info("gains revision %s set from ROS: %s", acked.revision, [p.name for p in params])
            return None
        if refusal is not None:
            return refusal_text(refusal)
        return f"no ack from the controller within {ACK_TIMEOUT_S} s: nothing changed"


class AdaptationTopics:
    """The controller's adaptation telemetry as ``~/impedance`` and ``~/tracking``."""

    def __init__(
        self, node: Node, session: zenoh.Session, robot: str, names: Sequence[str],
        rejects: RejectCounter,
    ) -> None:  # fmt: skip
        self._impedance = node.create_publisher(RosJointState, "~/impedance", 10)
        self._tracking = node.create_publisher(RosJointState, "~/tracking", 10)
        self._names = list(names)
        self._subscriber = bus.subscribe(
            session, keys.telemetry(robot, "adaptation"), AdaptationState, self._on_adaptation,
            rejects,
        )  # fmt: skip

    def _on_adaptation(self, state: AdaptationState, _sample: Any) -> None:
        sec, nanosec = divmod(state.stamp_ns, 1_000_000_000)
        for publisher, position, velocity, effort in (
            (self._impedance, state.stiffness, state.damping, state.feedforward),
            (self._tracking, state.error, state.error_rate, state.torque),
        ):
            msg = RosJointState(
                name=self._names, position=position, velocity=velocity, effort=effort
            )
            msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
            publisher.publish(msg)

    def close(self) -> None:
        self._subscriber.undeclare()
