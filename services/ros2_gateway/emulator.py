"""A ros2_control-like arm: an rclpy node over a pybullet arm, for tests and for people without
a robot (docs/ros2.md). Run it from .venv-ros2:

    .venv-ros2/bin/python -m services.ros2_gateway.emulator [--ros-args -p rate_hz:=500.0 ...]

What it serves, as a ros2_control stack with these controllers would:

- joint_state_broadcaster: ``joint_states`` (sensor_msgs/JointState) every step, the joints in
  alphabetical order (not the URDF's: a client must match them by name) plus ``extra_joints``
  standing still (as a gripper's would be); effort is the commanded effort.
- a forward effort controller (effort_controllers/JointGroupEffortController):
  ``<controller>/commands`` (std_msgs/Float64MultiArray) in the controller's joint order. As
  ros2_controllers' forward controllers do, it holds the last command forever (no timeout),
  drops a message with a non-finite value, and a command of the wrong length makes its update
  fail, which the controller manager answers by deactivating it (ros2_control >= Jazzy); an
  inactive controller ignores commands. With no active controller the emulated hardware
  applies zero effort (real hardware decides this itself: see docs/ros2.md).
- robot_state_publisher: ``robot_description`` (std_msgs/String, transient local).

Gravity is compensated by the emulated robot (``gravity_compensation``, on by default), as a
Franka's torque interface does and as bioimp's controller expects; the joints' own damping is
applied explicitly (bioimp.arm). Topics are relative: ``--ros-args -r __ns:=/arm`` moves them.

Parameters: ``urdf_path`` ("" = bioimp's Baxter left arm with ``tool``), ``controller``,
``joints`` (the controller's; [] = the URDF's order), ``rate_hz``, ``gravity_compensation``,
``extra_joints``, ``print_commands``, ``perturb_force`` (N, world frame, on the last link:
the push SIGUSR1 starts, for ``perturb_s``), ``stats_s`` (0: off). Test hooks: JSON lines on
stdout ({"event": ...}): ready, refused (with the count by reason), controller_deactivated,
perturbation (active true/false), command (every change of the held command, with
``print_commands``), stats (every ``stats_s``, since start: ``steps``, ``fresh``: steps that
applied a command received since the step before, ``commands`` received, ``late``: steps
started more than a period after their deadline; for ``bioimp bench ros2``).
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pybullet as pb
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

from bioimp.arm import connect, load
from bioimp.arm.urdf import urdf_text
from schemas.robot import NEUTRAL_POSE
from services.ros2_gateway.events import emit
from services.ros2_gateway.ros_link import qos
from services.ros2_gateway.urdf import parse

PAUSE = threading.Event()
"""Never set: its wait() is the loop's sleep to the next step."""


class ForwardController:
    """ros2_controllers' forward command controller, as far as a client can tell."""

    def __init__(self, joints: Sequence[str]) -> None:
        self.joints = tuple(joints)
        self.active = True
        self.held: tuple[float, ...] | None = None
        """The last accepted command (None: none yet); replaced whole, so readers need no lock."""

    def receive(self, data: Sequence[float]) -> str | None:
        """Take a command; a reason if it is dropped (the held command stays)."""
        if not self.active:
            return "inactive"
        if not all(map(math.isfinite, data)):
            return "non_finite"
        self.held = tuple(data)
        return None

    def update(self) -> tuple[float, ...] | str | None:
        """The efforts to write this step; None before any command (nothing written); a reason
        when the update fails (wrong length), after which the manager deactivates it."""
        held = self.held
        if held is None or not self.active:
            return None
        if len(held) != len(self.joints):
            return "command_length"
        return held


@dataclass
class Plant:
    """The pybullet arm: movable joints by name, torques in, state out."""

    client: int
    body: int
    names: tuple[str, ...]
    """URDF order."""
    indices: tuple[int, ...]
    damping: np.ndarray

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        states = pb.getJointStates(self.body, self.indices, physicsClientId=self.client)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def gravity(self, q: np.ndarray) -> np.ndarray:
        zeros = [0.0] * len(self.indices)
        return np.array(
            pb.calculateInverseDynamics(
                self.body, list(q), zeros, zeros, physicsClientId=self.client
            )
        )

    def step(self, tau: np.ndarray, force: Sequence[float] | None = None) -> None:
        if force is not None:  # pybullet clears external forces after each step
            link = self.indices[-1]
            at = pb.getLinkState(self.body, link, physicsClientId=self.client)[0]
            pb.applyExternalForce(
                self.body, link, list(force), at, pb.WORLD_FRAME, physicsClientId=self.client
            )
        pb.setJointMotorControlArray(
            self.body,
            self.indices,
            pb.TORQUE_CONTROL,
            forces=list(tau),
            physicsClientId=self.client,
        )
        pb.stepSimulation(physicsClientId=self.client)


def plant(urdf_path: str, tool: str, dt_s: float) -> tuple[Plant, str]:
    """The arm and its URDF text: bioimp's Baxter left arm, or any URDF file."""
    client = connect(dt=dt_s)
    if not urdf_path:
        arm = load(client, tool, NEUTRAL_POSE)
        names = parse(urdf_text(tool)).names
        return Plant(client, arm.body, names, arm.joints, arm.damping), urdf_text(tool)
    with open(urdf_path) as f:
        text = f.read()
    names = parse(text).names
    body = pb.loadURDF(
        urdf_path, useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=client
    )
    by_name = {}
    for index in range(pb.getNumJoints(body, physicsClientId=client)):
        by_name[pb.getJointInfo(body, index, physicsClientId=client)[1].decode()] = index
        pb.changeDynamics(
            body, index, linearDamping=0.0, angularDamping=0.0, physicsClientId=client
        )
    indices = tuple(by_name[n] for n in names)
    # Torque control: the default velocity motors would otherwise hold every joint.
    pb.setJointMotorControlArray(
        body, indices, pb.VELOCITY_CONTROL, forces=[0.0] * len(indices), physicsClientId=client
    )
    return Plant(client, body, names, indices, np.zeros(len(names))), text


class Emulator(Node):
    def __init__(self) -> None:
        super().__init__("ros2_control_emulator")
        p = self.declare_parameter
        self.rate_hz = float(p("rate_hz", 500.0).value)
        if not 10.0 <= self.rate_hz <= 2000.0:
            raise SystemExit(f"rate_hz must be 10..2000, not {self.rate_hz}")
        tool = str(p("tool", "gripper").value)
        self.plant, urdf = plant(str(p("urdf_path", "").value), tool, 1.0 / self.rate_hz)
        controller = str(p("controller", "effort_controller").value)
        joints = list(p("joints", Parameter.Type.STRING_ARRAY).value or self.plant.names)
        unknown = sorted(set(joints) - set(self.plant.names))
        if unknown or len(set(joints)) != len(joints):
            raise SystemExit(f"controller joints must be distinct URDF joints: {joints}")
        self.controller = ForwardController(joints)
        # commands[k] drives plant joint to_plant[k]
        self.to_plant = np.array([self.plant.names.index(j) for j in joints])
        self.gravity_compensation = bool(p("gravity_compensation", True).value)
        self.print_commands = bool(p("print_commands", False).value)
        extra = list(p("extra_joints", Parameter.Type.STRING_ARRAY).value or [])
        self.perturb_force = list(p("perturb_force", [0.0, 0.0, -15.0]).value)
        self.perturb_steps = int(float(p("perturb_s", 2.0).value) * self.rate_hz)
        self.perturb_left = 0
        self.push = threading.Event()
        """Set by SIGUSR1's handler; the loop starts the push (and says so) at its next step."""
        self.refused: dict[str, int] = {}
        self.stats_steps = int(float(p("stats_s", 0.0).value) * self.rate_hz)
        self.commands = 0

        self.description = self.create_publisher(
            String, "robot_description", qos(latched=True, depth=1)
        )
        self.description.publish(String(data=urdf))
        self.states = self.create_publisher(JointState, "joint_states", qos("reliable", 10))
        self.create_subscription(
            Float64MultiArray, f"{controller}/commands", self.on_command, qos("reliable", 1)
        )
        # Alphabetical with the extra joints: plant joint i is message slot slot[i].
        order = sorted([*self.plant.names, *extra])
        self.slot = [order.index(n) for n in self.plant.names]
        self.message = JointState()
        self.message.name = order
        self.width = len(order)
        self.stop = threading.Event()
        emit(
            "ready", joints=list(self.plant.names), controller_joints=joints,
            command_topic=self.resolve_topic_name(f"{controller}/commands"), rate_hz=self.rate_hz,
        )  # fmt: skip

    def on_command(self, msg: Any) -> None:
        before = self.controller.held
        reason = self.controller.receive(msg.data)
        self.commands += 1
        if reason is not None:
            self.refuse(reason)
        elif self.print_commands and self.controller.held != before:
            emit("command", data=list(self.controller.held or ()))

    def refuse(self, reason: str) -> None:
        self.refused[reason] = self.refused.get(reason, 0) + 1
        emit("refused", reason=reason, counts=dict(self.refused))

    def run(self) -> None:
        """Step the physics at ``rate_hz`` on absolute deadlines; publish after every step."""
        period_ns = int(1e9 / self.rate_hz)
        deadline = time.monotonic_ns()
        position = [0.0] * self.width
        velocity = [0.0] * self.width
        effort = [0.0] * self.width
        applied = np.zeros(len(self.plant.names))
        steps = fresh = late = 0
        last_held = self.controller.held
        while not self.stop.is_set():
            q, qd = self.plant.state()
            held = self.controller.held  # replaced whole by each accepted command
            fresh += held is not last_held
            last_held = held
            command = self.controller.update()
            if isinstance(command, str):
                self.controller.active = False
                self.refuse(command)
                emit("controller_deactivated", reason=command)
                command = None
            applied[:] = 0.0
            if command is not None:
                applied[self.to_plant] = command
            tau = applied - self.plant.damping * qd
            if self.gravity_compensation:
                tau = tau + self.plant.gravity(q)
            if self.push.is_set():
                self.push.clear()
                self.perturb_left = self.perturb_steps
                emit("perturbation", active=True, force=self.perturb_force)
            pushing = self.perturb_left > 0
            self.plant.step(tau, self.perturb_force if pushing else None)
            if pushing:
                self.perturb_left -= 1
                if self.perturb_left == 0:
                    emit("perturbation", active=False)
            q, qd = self.plant.state()
            for i, k in enumerate(self.slot):
                position[k], velocity[k], effort[k] = float(q[i]), float(qd[i]), float(applied[i])
            self.message.header.stamp = self.get_clock().now().to_msg()
            self.message.position, self.message.velocity = position, velocity
            self.message.effort = effort
            self.states.publish(self.message)
            steps += 1
            if self.stats_steps and steps % self.stats_steps == 0:
                emit("stats", steps=steps, fresh=fresh, commands=self.commands, late=late)
            deadline += period_ns
            wait_ns = deadline - time.monotonic_ns()
            late += wait_ns < -period_ns
            if wait_ns > 0:
                PAUSE.wait(wait_ns / 1e9)
            elif wait_ns < -100 * period_ns:
                deadline = time.monotonic_ns()  # far behind (a stall): resume, do not race


def main(argv: Sequence[str] | None = None) -> int:
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    node = Emulator()
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    signal.signal(signal.SIGTERM, lambda *_: node.stop.set())
    signal.signal(signal.SIGINT, lambda *_: node.stop.set())
    signal.signal(signal.SIGUSR1, lambda *_: node.push.set())
    spinner.start()
    try:
        node.run()
    finally:
        executor.shutdown(timeout_sec=1.0)
        spinner.join(1.0)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
