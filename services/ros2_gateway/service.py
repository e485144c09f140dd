"""The ROS 2 gateway process: a ros2_control arm behind the Zenoh contract the simulator serves.

Threads:

- the link's io executor thread: each /joint_states message, matched by name (ros_link.py),
  becomes a JointState on Zenoh at once, at the robot's rate; an over-speed in torque mode
  zeroes the efforts there.
- the link's node executor thread: the gains parameters (a set waits there for the
  controller's ack, adaptation.py) and the description.
- Zenoh's receive thread (through the robot-side shell, services/robot_side): each
  JointCommand is checked and saturated to the SafetyLimits and published on
  /<controller>/commands, all under ``Ros2Gateway.lock``: an rclpy keep-last publish does not
  block, and under the lock no torque can follow the zero of an e-stop, a trip or the exit.
  Only the first command answering each state is forwarded (a controller on its own 1 kHz
  clock answers a 500 Hz arm twice; the forward controller applies one command per update,
  and each publish costs both ends a DDS delivery and an rclpy callback); a later one for the
  same state feeds the watchdog only. The adaptation telemetry goes to ROS from here too.
- the shell's query threads (limits, e-stop) and its status thread (RobotStatus once a second).
- the main thread: the command watchdog, health and ``~/bridge_latency`` once a second.

Safe mode is zero effort: a forward command controller holds the last command forever, so
every way out of torque mode (watchdog, stale state, over-speed, e-stop, exit) publishes zeros
once. Holding a posture instead would need a controller switch to a position controller
(controller_manager_msgs/SwitchController, no PyPI wheel) or the gateway streaming a PD hold,
which dies with it (docs/ros2.md, "Safety across the bridge").
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any, Final

from rcl_interfaces.msg import ParameterDescriptor
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from bioimp.arm.models import from_urdf
from bioimp.runtime import bus
from bioimp.runtime.bus import CONTROL
from bioimp.runtime.timing import AnswerLatency
from schemas import keys
from schemas.codec import encode
from schemas.description import RobotDescription
from schemas.messages import ErrorReply, JointCommand, JointState, SafetyLimits
from schemas.status import LATENCY_BUCKET_US, RobotBackend, RobotMode
from services.robot_side import RobotShell
from services.robot_side.forwarding import Forwarding
from services.robot_side.limits import overspeed
from services.ros2_gateway.adaptation import AdaptationTopics, GainsParameters
from services.ros2_gateway.ros_link import LinkConfig, RosLink, State
from services.ros2_gateway.settings import Ros2GatewaySettings

log = logging.getLogger("bioimp.ros2_gateway")

WATCHDOG_PERIOD_S = 0.005
"""Main loop period: the watchdog trips at most this much after command_timeout_s."""
CONNECTED_S = 1.0
"""ROS counts as connected while a joint state arrived within this long."""
BRIDGE_PERIOD_S = 1.0
"""``~/bridge_latency`` is published this often."""


class Ros2Gateway:
    """The backend of the robot-side shell over a RosLink (safety layer 2)."""

    backend: Final[RobotBackend] = "ros2"

    def __init__(self, settings: Ros2GatewaySettings, node: bus.Node) -> None:
        self.settings = settings
        self.names = list(settings.joints)
        self.lock = threading.Lock()
        self.limits = SafetyLimits()
        self.mode: RobotMode = "safe"
        self.estop_reason = self.estop_source = ""
        self.closing = False
        self.link: RosLink | None = None
        self.state: State | None = None
        self.state_ns = 0
        self.book = Forwarding(1.0 / settings.state_rate_hint_hz, len(self.names))
        self.zeroed = 0
        self.bridge = AnswerLatency()
        """A state's ROS stamp -> the first command answering it handed to DDS (epoch ns)."""
        self.answered_seq = -1
        """The newest state a forwarded command answered: later ones for it are not sent."""
        self.state_pub = node.publisher(keys.joint_state(settings.robot), JointState, CONTROL)
        self._description: RobotDescription | None = None  # from /robot_description, once read
        self.shell = RobotShell(node, settings.robot, self, fine_labels=False)
        self.rejects = self.shell.rejects

    # --- ROS side (the link's executor thread) ---------------------------------------------

    def on_ros_state(self, state: State) -> None:
        now = time.monotonic_ns()
        with self.lock:
            seq = self.state_pub.next_seq()
            self.state, self.state_ns = state, now
            fast = self.book.state_in(seq, now, state.velocity, self.limits, self.mode == "torque")
            if fast is not None:
                self._enter_safe(f"{self.names[fast]} over velocity_max")
            last_efforts = self.book.last_efforts
            self.bridge.published(seq, state.stamp_ns)
        stamp_ns = time.time_ns()
        self.shell.answers.published(seq, stamp_ns)
        self.book.state_out(stamp_ns, state.stamp_ns)
        # Not validated again: the link let only finite values of the configured joints through.
        self.state_pub.put_raw(
            encode(
                JointState.model_construct(
                    seq=seq, stamp_ns=stamp_ns, name=self.names, position=list(state.position),
                    velocity=list(state.velocity),
                    effort=list(state.effort) if state.effort else last_efforts,
                )
            )
        )  # fmt: skip

    # --- Zenoh side (the shell's threads) --------------------------------------------------

    def apply(self, command: JointCommand) -> str | None:
        now = time.monotonic_ns()
        with self.lock:
            reason = self._refusal(command, now)
            if reason is not None:
                return reason
            assert self.state is not None and self.link is not None
            torque = self.mode == "torque"
            if torque and command.state_seq <= self.answered_seq:
                self.book.watchdog.fed(now)  # the controller is alive; the arm has its answer
                return None
            efforts, acted = self.book.saturated(
                command.effort, self.limits, self.state.position, now, torque
            )
            refused = self.link.send(efforts)
            if refused is not None:  # cannot happen after saturate; the link still guards
                return f"ros_{refused}"
            self.book.sent(efforts, acted, now)
            self.answered_seq = command.state_seq
            self.bridge.answered(command.state_seq, time.time_ns())
            if not torque:
                log.info("forwarding efforts to %s", self.link.commands.topic_name)
                self.mode = "torque"
        return None

    def _refusal(self, command: JointCommand, now: int) -> str | None:
        """Why ``command`` must not reach the motors, or None. Caller holds the lock."""
        first = self.book.refusal(
            command.state_seq, now, self.limits, closing=self.closing, estop=self.mode == "estop"
        )
        if first is not None:
            return first
        fresh_s = self.book.fresh_s(self.limits)
        if self.state is None or self.link is None or now - self.state_ns > fresh_s * 1e9:
            return "no_fresh_robot_state"
        if overspeed(self.state.velocity, self.limits) is not None:
            return "overspeed"
        return None

    def engage(self, reason: str, source: str) -> None:
        with self.lock:
            if self.mode == "estop":
                return
            self._zero()
            self.mode = "estop"
            self.estop_reason, self.estop_source = reason[:200], source[:64]
            log.warning("E-STOP latched (%s): %s; zero efforts commanded", source, reason)

    def reset(self, source: str) -> ErrorReply | None:
        with self.lock:
            if self.mode == "estop":
                log.warning("e-stop reset by %s: safe (zero effort) until commanded", source)
            self.mode = "safe"
            self.estop_reason = self.estop_source = ""
        return None

    def estop(self) -> tuple[bool, str, str]:
        with self.lock:
            return self.mode == "estop", self.estop_reason, self.estop_source

    def limits_in_force(self) -> SafetyLimits:
        with self.lock:
            return self.limits

    def description(self) -> RobotDescription:
        """The arm as its ``/robot_description`` says (the configured joints, in their order);
        until ROS has served it, a refusal the controller reports as its reason to wait."""
        if self._description is None:
            raise RuntimeError("no /robot_description read from ROS yet")
        return self._description

    def describe(self, urdf: str, name: str) -> None:
        model = from_urdf(name, urdf, arm_joints=tuple(self.settings.joints))
        description = model.description(self.settings.gravity_compensation)
        with self.lock:
            if self.limits.revision == 0:  # never set: the arm's own caps, as the sim starts
                self.limits = description.limits(
                    command_timeout_s=self.limits.command_timeout_s,
                    state_timeout_s=self.limits.state_timeout_s,
                )
        self._description = description

    def set_limits(self, limits: SafetyLimits) -> int:
        with self.lock:
            self.limits = limits
            return self.book.stamps.last_seq + 1

    def _zero(self) -> None:
        """Zero efforts at the forward controller (it holds them). Caller holds the lock."""
        self.book.zeroed()
        if self.link is not None and self.link.zero():
            self.zeroed += 1

    def _enter_safe(self, why: str) -> None:
        self._zero()
        self.mode = "safe"
        log.warning("safe mode: %s; zero efforts commanded", why)

    # --- main loop -------------------------------------------------------------------------

    def watchdog(self, now: int) -> None:
        """Torque mode ends on command silence or stale robot state."""
        with self.lock:
            if self.mode != "torque":
                return
            timeout_s = self.limits.command_timeout_s
            if self.book.watchdog.expired(now, timeout_s * 1e9):
                self._enter_safe(f"no command for {timeout_s * 1e3:.0f} ms")
            elif now - self.state_ns > self.book.fresh_s(self.limits) * 1e9:
                self._enter_safe("no fresh /joint_states")

    def close(self) -> None:
        """No command is forwarded from here on; the link zeroes the efforts as it closes."""
        with self.lock:
            self.closing = True
            if self.mode == "torque":
                self.mode = "safe"

    def status(self, final: bool) -> dict[str, Any]:
        with self.lock:
            return {
                "clock": "robot",
                "mode": self.mode,
                "gravity_compensation": self.settings.gravity_compensation,
                **self.book.counters(),
                "limit_ticks": {**self.book.limit_ticks, "zeroed": self.zeroed},
                "limits_revision": self.limits.revision,
                "ros_connected": time.monotonic_ns() - self.state_ns < CONNECTED_S * 1e9,
            }


def declare_parameters(link: RosLink, settings: Ros2GatewaySettings, command: list[str]) -> None:
    """Every setting as a read-only ROS 2 parameter of the gateway node (`ros2 param get`)."""
    values: dict[str, Any] = {
        "robot": settings.robot, "namespace": settings.namespace,
        "controller": settings.controller, "joints": settings.joints, "command_joints": command,
        "ros_domain_id": -1 if settings.ros_domain_id is None else settings.ros_domain_id,
        "state_reliability": settings.state_reliability,
        "state_rate_hint_hz": settings.state_rate_hint_hz,
        "gravity_compensation": settings.gravity_compensation,
        "zenoh_connect": list(settings.connect) or [""],
    }  # fmt: skip
    for name, value in values.items():  # a descriptor each: rclpy writes the type into it
        link.node.declare_parameter(name, value, ParameterDescriptor(read_only=True))


def main(settings: Ros2GatewaySettings, stop: threading.Event) -> int:
    with bus.Node.open(settings, stop=stop) as node:
        gateway = Ros2Gateway(settings, node)
        gateway.shell.start()  # an e-stop engaged elsewhere is latched before ROS is up
        gateway.shell.publish_status()
        config = LinkConfig(
            namespace=settings.namespace, controller=settings.controller,
            joints=tuple(settings.joints), command_joints=tuple(settings.command_joints),
            domain_id=settings.ros_domain_id, state_reliability=settings.state_reliability,
        )  # fmt: skip
        # The link counts refused ROS input with the shell's counter: one RobotStatus.rejected.
        link = RosLink(config, gateway.on_ros_state, settings.node_name, rejects=gateway.rejects)
        closing: list[Callable[[], None]] = []
        try:
            log.info("waiting for %s", link.node.resolve_topic_name("robot_description"))
            warned = False
            while (description := link.wait_description(0.5)) is None:
                if stop.is_set():
                    return 0
                refused = {k: v for k, v in gateway.rejects.snapshot().items() if "desc" in k}
                if refused and not warned:
                    warned = True
                    log.error("robot description refused: %s (docs/ros2.md)", refused)
            gateway.describe(description.urdf, description.robot)
            declare_parameters(link, settings, list(settings.command_joints or description.names))
            with gateway.lock:
                gateway.link = link
            gains = GainsParameters(link.node, node.session, settings.robot, gateway.rejects)
            gains.start()
            closing.append(gains.close)
            telemetry = AdaptationTopics(
                link.node, node.session, settings.robot, gateway.names, gateway.rejects
            )
            closing.append(telemetry.close)
            log.info(
                "ros2 gateway ready: %s (%d joints) <-> Zenoh %s", description.robot,
                len(description.names), keys.joint_state(settings.robot).rsplit("/", 1)[0],
            )  # fmt: skip
            _run(gateway, link, stop)
        finally:
            gateway.close()
            link.zero()  # first: the arm holds zero however long the rest takes
            for close in reversed(closing):  # nothing reaches ROS from Zenoh any more
                close()
            link.close()
    return 0


def bridge_message(histogram: Any) -> Float64MultiArray:
    """The bridge's latency histogram as a labelled Float64MultiArray."""
    size = len(histogram)
    msg = Float64MultiArray(data=[float(c) for c in histogram])
    msg.layout.dim = [
        MultiArrayDimension(
            label=f"states_answered_per_{LATENCY_BUCKET_US}us_since_start", size=size, stride=size
        )
    ]
    return msg


def _run(gateway: Ros2Gateway, link: RosLink, stop: threading.Event) -> None:
    declared = False
    bridge = link.node.create_publisher(Float64MultiArray, "~/bridge_latency", 1)
    next_bridge_s = time.monotonic()
    while not stop.wait(WATCHDOG_PERIOD_S):
        gateway.watchdog(time.monotonic_ns())
        if not declared and gateway.state is not None:
            declared = True
            gateway.shell.ready()
            log.info("joint states arriving: health/robot declared")
        if time.monotonic() >= next_bridge_s:
            next_bridge_s += BRIDGE_PERIOD_S
            with gateway.lock:
                histogram = gateway.bridge.histogram.copy()
            bridge.publish(bridge_message(histogram))
