"""The ROS 2 side of the gateway, independent of Zenoh: a ros2_control arm seen through its
standard interfaces (docs/ros2.md).

- ``/joint_states`` (sensor_msgs/JointState, from joint_state_broadcaster): joints matched by
  name in any order, filtered to the configured joints; a message with a configured joint
  missing, repeated names, mismatched lengths or a non-finite value is refused and counted.
- ``/<controller>/commands`` (std_msgs/Float64MultiArray, a forward effort controller): efforts
  in the controller's joint order; a wrong length or a non-finite value is refused here, before
  the controller (which would drop NaN itself but fail on a wrong length).
- ``/robot_description`` (std_msgs/String, transient local, from robot_state_publisher): joint
  names and limits (services/ros2_gateway/urdf.py).

Runs inside a ROS 2 interpreter (.venv-ros2). One context per link, so the ROS domain is the
link's own. Two nodes, each spun by an executor thread of its own: ``io_node``
(``<node_name>_io``: /joint_states in, commands out, nothing else, no parameter services) hands
states to ``on_state``; ``node`` (the description, parameters, anything the embedding service
adds) may block in a callback (a parameter set waits for the controller's ack) without delaying
a state. rclpy's executor rebuilds its wait set from every entity of its nodes on each wake-up,
so the hot path's node holds two.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import rclpy
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

from bioimp.runtime.rejects import RejectCounter
from services.ros2_gateway.urdf import Description, DescriptionError, parse

Reliability = Literal["reliable", "best_effort"]


def qos(
    reliability: Reliability = "reliable", depth: int = 10, latched: bool = False
) -> QoSProfile:
    """A keep-last profile; ``latched`` is transient local (robot_state_publisher's description)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=(
            ReliabilityPolicy.RELIABLE
            if reliability == "reliable"
            else ReliabilityPolicy.BEST_EFFORT
        ),
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def topic(namespace: str, name: str) -> str:
    """``name`` under ``namespace`` ("" or "/arm": "/arm/joint_states")."""
    return "/" + "/".join(p for p in (*namespace.split("/"), *name.split("/")) if p)


@dataclass(frozen=True, slots=True)
class LinkConfig:
    namespace: str = ""
    """Prefix of every topic, e.g. "/fr3" for /fr3/joint_states."""
    controller: str = "effort_controller"
    joints: tuple[str, ...] = ()
    """The joints bioimp controls, in its order; () means all the description's."""
    command_joints: tuple[str, ...] = ()
    """The forward controller's joint order (its ``joints`` parameter); () means the URDF's."""
    domain_id: int | None = None
    """The ROS domain; None: $ROS_DOMAIN_ID, as every ROS node (0 without it)."""
    state_reliability: Reliability = "best_effort"
    """best_effort takes the newest state and drops late ones (a reliable publisher, as
    joint_state_broadcaster's, matches either); reliable queues them."""
    state_depth: int = 10
    command_reliability: Reliability = "reliable"
    """Reliable, as the forward controller subscribes (a best-effort publisher would not match)."""
    command_depth: int = 1


@dataclass(frozen=True, slots=True)
class State:
    """One /joint_states message in the configured joint order."""

    stamp_ns: int
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]
    """Empty when the message carries none (JointState allows it)."""


class StateFilter:
    """JointState (names, arrays) to the configured joints' values, or a refusal reason."""

    def __init__(self, joints: Sequence[str]) -> None:
        self.joints = tuple(joints)
        self._order: tuple[str, ...] = ()
        self._index: tuple[int, ...] = ()

    def pick(
        self, names: Sequence[str], position: Sequence[float], velocity: Sequence[float],
        effort: Sequence[float],
    ) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]] | str:  # fmt: skip
        order = tuple(names)
        if order != self._order:  # the index map is rebuilt only when the name order changes
            if len(set(order)) != len(order):
                return "duplicate_names"
            where = {n: i for i, n in enumerate(order)}
            missing = [j for j in self.joints if j not in where]
            if missing:
                return "missing_joints"
            self._order, self._index = order, tuple(where[j] for j in self.joints)
        n = len(order)
        if len(position) != n or len(velocity) not in (0, n) or len(effort) not in (0, n):
            return "lengths"
        if not velocity:
            return "no_velocity"  # the controller's damping needs it
        q = tuple(position[i] for i in self._index)
        qd = tuple(velocity[i] for i in self._index)
        tau = tuple(effort[i] for i in self._index) if effort else ()
        if not all(map(math.isfinite, q + qd + tau)):
            return "non_finite"
        return q, qd, tau


class RosLink:
    """States in, efforts out, the description read: the gateway's ROS 2 side."""

    def __init__(
        self,
        config: LinkConfig,
        on_state: Callable[[State], None] | None = None,
        node_name: str = "bioimp_gateway",
        args: Sequence[str] = (),
        rejects: RejectCounter | None = None,
    ) -> None:
        self.config = config
        self.rejects = RejectCounter(node_name) if rejects is None else rejects
        self.description: Description | None = None
        self.states = 0
        self._on_state = on_state
        self._filter: StateFilter | None = None
        self._command_order: tuple[int, ...] = ()
        self._described = threading.Event()
        self.context = Context()
        # The service embedding the link owns the signals (rclpy would shut down on SIGTERM).
        rclpy.init(
            args=list(args), context=self.context, domain_id=config.domain_id,
            signal_handler_options=SignalHandlerOptions.NO,
        )  # fmt: skip
        self.node = Node(node_name, context=self.context)
        self.io_node = Node(
            f"{node_name}_io", context=self.context, start_parameter_services=False,
            enable_rosout=False,
        )  # fmt: skip
        ns = config.namespace
        self.node.create_subscription(
            String, topic(ns, "robot_description"), self._on_description, qos(latched=True, depth=1)
        )
        self.io_node.create_subscription(
            JointState, topic(ns, "joint_states"), self._on_joint_state,
            qos(config.state_reliability, config.state_depth),
        )  # fmt: skip
        self.commands = self.io_node.create_publisher(
            Float64MultiArray, topic(ns, f"{config.controller}/commands"),
            qos(config.command_reliability, config.command_depth),
        )  # fmt: skip
        self._message = Float64MultiArray()
        self._executors: list[SingleThreadedExecutor] = []
        self._threads: list[threading.Thread] = []
        for node, name in ((self.io_node, "ros2-link-io"), (self.node, "ros2-link")):
            executor = SingleThreadedExecutor(context=self.context)
            executor.add_node(node)
            thread = threading.Thread(target=self._spin, args=(executor,), name=name, daemon=True)
            self._executors.append(executor)
            self._threads.append(thread)
            thread.start()

    @staticmethod
    def _spin(executor: SingleThreadedExecutor) -> None:
        with contextlib.suppress(ExternalShutdownException):
            executor.spin()

    # -- the description ------------------------------------------------------------------

    def _on_description(self, msg: Any) -> None:
        try:
            description = parse(msg.data)
        except DescriptionError as e:
            self.rejects.reject(f"description_{e.reason}", str(e))
            return
        joints = self.config.joints or description.names
        command = self.config.command_joints or description.names
        unknown = sorted(set(joints) - set(description.names)) + sorted(
            set(command) - set(description.names)
        )
        if unknown or not set(joints) <= set(command):
            self.rejects.reject(
                "description_joints", f"not in the URDF or the controller: {unknown}"
            )
            return
        # bioimp's order -> the controller's: commands[k] = efforts[order[k]] (0 for others).
        self._command_order = tuple(joints.index(c) if c in joints else -1 for c in command)
        self._filter = StateFilter(joints)
        self.description = description
        self._described.set()

    def wait_description(self, timeout_s: float) -> Description | None:
        self._described.wait(timeout_s)
        return self.description

    @property
    def joints(self) -> tuple[str, ...]:
        return self._filter.joints if self._filter is not None else ()

    # -- states ---------------------------------------------------------------------------

    def _on_joint_state(self, msg: Any) -> None:
        picker = self._filter
        if picker is None:
            return  # not an error: states flow before the latched description arrives
        picked = picker.pick(msg.name, msg.position, msg.velocity, msg.effort)
        if isinstance(picked, str):
            self.rejects.reject(f"joint_state_{picked}", f"names {list(msg.name)[:20]}")
            return
        self.states += 1
        if self._on_state is not None:
            stamp = msg.header.stamp
            self._on_state(State(stamp.sec * 1_000_000_000 + stamp.nanosec, *picked))

    # -- commands -------------------------------------------------------------------------

    def send(self, efforts: Sequence[float]) -> str | None:
        """Publish ``efforts`` (Nm, bioimp's joint order) in the controller's order; a refusal
        reason instead if they are not one finite value per joint, or before the description."""
        if self._filter is None:
            reason = "no_description"
        elif len(efforts) != len(self._filter.joints):
            reason = "effort_length"
        elif not all(map(math.isfinite, efforts)):
            reason = "effort_non_finite"
        else:
            self._message.data = [efforts[i] if i >= 0 else 0.0 for i in self._command_order]
            self.commands.publish(self._message)
            return None
        self.rejects.reject(reason, f"{len(efforts)} efforts")
        return reason

    def zero(self) -> bool:
        """Publish zero efforts (the forward controller holds them); False before a description."""
        if self._filter is None:
            return False
        self._message.data = [0.0] * len(self._command_order)
        self.commands.publish(self._message)
        return True

    def close(self, timeout_s: float = 1.0) -> None:
        """Zero the efforts (delivered before the node goes), then leave the ROS graph, all
        within about ``timeout_s`` (a service must stop within 1 s)."""
        deadline = time.monotonic() + timeout_s

        def left() -> float:
            return max(deadline - time.monotonic(), 0.05)

        if self.zero():
            self.commands.wait_for_all_acked(Duration(seconds=left() / 2))
        for executor in self._executors:
            executor.shutdown(timeout_sec=left())
        for thread in self._threads:  # before the nodes go: a spinning executor would use them
            thread.join(left())
        self.io_node.destroy_node()
        self.node.destroy_node()
        if self.context.ok():
            self.context.shutdown()
