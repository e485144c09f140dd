"""A Baxter interface emulator: a ROS 1 node serving Baxter's topics over the pybullet arm model.

For tests and for people without a robot. Run it with a ROS-capable Python next to a ROS
master, then point `bioimp gateway` at the same master:

    rosmaster --core -p 11311 &
    .venv-ros/bin/python -m services.baxter_gateway.emulator
    .venv-ros/bin/bioimp gateway

It behaves the way Baxter's SDK 1.2.0 documents the robot (docs/gateway.md has the details):

- /robot/joint_states (sensor_msgs/JointState): all 17 joints in alphabetical order, both
  arms from the physics (one pybullet world), head and torso standing still (torso_t0 at
  about -12.566). With --arms left (or right) the other arm is reported standing still and
  its commands are refused.
- /robot/state (baxter_core_msgs/AssemblyState) at --robot-state-rate and on every change.
- /robot/set_super_enable (Bool), /robot/set_super_stop, /robot/set_super_reset (Empty):
  enable / stop (motors off, stays stopped) / reset (clears a stop, leaves it disabled; refused
  while the emulated e-stop button is pressed).
- /robot/limb/<side>/joint_command (baxter_core_msgs/JointCommand), each arm on its own:
  POSITION_MODE and RAW_POSITION_MODE hold the given angles, TORQUE_MODE applies the given
  torques; without a new command for the limb's joint_command_timeout (Float64, default
  0.2 s) torque mode falls back to position mode holding the current angles. Enable, stop and
  reset are the robot's: they act on both arms at once.
- Gravity compensation on in every mode while enabled, unless Empty arrives on the limb's
  suppress_gravity_compensation faster than 5 Hz (it lapses 0.2 s after the last one).
  Passive S1 springs carry 70% of S1's gravity load in every state, as Baxter's do.
- The left arm is the project's Baxter figures with --tool; the right arm is the mirrored arm
  of the example-robot-data URDF (bioimp.arm.models' baxter-right), its hand without gripper.

It is not Baxter: velocity mode, endpoint_state, gravity_compensation_torques, the head, the
grippers and the cuffs are not emulated (suppress_cuff_interaction is only tracked: an event
says when it starts and lapses, 0.2 s after the last message as for gravity compensation).
Until the first enable the arm rests where it starts; after a disable or stop it sinks under
gravity against heavy joint damping (motors off, like Baxter's arms going limp).

Test hooks: every state change is printed as one JSON line on stdout ({"event": ...}; an
arm's own events carry its "side");
SIGUSR1 applies the --perturb-* wrench for --perturb-duration (to the arm whose link it
names); SIGUSR2 presses the emulated e-stop button, a second SIGUSR2 releases it;
--trace-torque prints every TORQUE_MODE command as it arrives (the torques a robot side
applied, for the gateway's rate-limit test).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import partial
from typing import Any, Final, Literal, get_args

from bioimp.runtime.settings import LogLevel
from schemas.robot import EFFORT_LIMIT, NEUTRAL_POSE, Side, joint_names

from .baxter_msgs import AssemblyState, JointCommand

log = logging.getLogger("bioimp.emulator")

SIDES: Final[tuple[Side, ...]] = get_args(Side)
ALL_JOINTS = tuple(sorted(("head_nod", "head_pan", "torso_t0", *(
    name for side in SIDES for name in joint_names(side)))))  # fmt: skip
"""The 17 names in one /robot/joint_states message, alphabetical as a real Baxter sends them."""
TORSO_T0 = -12.566
"""What a real Baxter reports for torso_t0 (meaningless; included for realism)."""
DEFAULT_COMMAND_TIMEOUT_S = 0.2
SUPPRESSION_LAPSE_S = 0.2
"""Suppression must be renewed faster than 5 Hz."""
HOLD_KP = (300.0, 300.0, 150.0, 150.0, 40.0, 40.0, 20.0)
"""Nm/rad, the emulated position controller (Baxter's own gains are not published)."""
HOLD_KD = (25.0, 25.0, 10.0, 10.0, 2.0, 2.0, 0.2)
"""Nm s/rad. Damping is applied explicitly once per 1 ms step, so each joint's total (this plus
its own 0.7) must stay well under 2 I / dt: W2 carries only ~0.0009 kg m^2 on the left arm and
~0.0008 on the right (bounds 1.8 and 1.5)."""
LIMP_DAMPING = (40.0, 40.0, 20.0, 20.0, 4.0, 4.0, 0.2)
"""Nm s/rad with the motors off: the gearboxes make the arm sink slowly rather than drop
(W2 again kept inside the explicit-damping bound)."""
S1_SPRING_SHARE = 0.7
"""Share of S1's gravity load carried by Baxter's passive gravity-offload springs (their real
curve is not published). Holding the arm at the neutral pose takes about 50 Nm at S1, at the
actuator's limit, which is why Baxter has them; the built-in gravity compensation only adds
what the springs do not carry."""

Mode = Literal["resting", "disabled", "position", "torque"]


def emit(event: str, **fields: Any) -> None:
    """One JSON line on stdout: the emulator's observable events (tests read them)."""
    sys.stdout.write(json.dumps({"event": event, **fields}) + "\n")
    sys.stdout.flush()


@dataclass
class Perturbation:
    link: str
    force: tuple[float, float, float]
    duration_s: float


@dataclass
class RobotFlags:
    enabled: bool = False
    stopped: bool = False
    error: bool = False
    estop_button: int = AssemblyState.ESTOP_BUTTON_UNPRESSED
    estop_source: int = AssemblyState.ESTOP_SOURCE_NONE

    def message(self) -> AssemblyState:
        return AssemblyState(
            ready=self.enabled and not self.stopped,
            enabled=self.enabled,
            stopped=self.stopped,
            error=self.error,
            estop_button=self.estop_button,
            estop_source=self.estop_source,
        )


@dataclass
class LimbInputs:
    """One arm's topics, as its callbacks left them (under ``Inputs.lock``)."""

    command_mode: int = 0
    command: dict[str, float] = field(default_factory=dict)
    command_ns: int = 0
    new_command: bool = False
    command_timeout_s: float = DEFAULT_COMMAND_TIMEOUT_S
    gravity_suppressed_ns: int = 0
    cuff_suppressed_ns: int = 0


@dataclass
class Inputs:
    """What ROS callbacks and signals hand to the physics loop, under ``lock``."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    flags: RobotFlags = field(default_factory=RobotFlags)
    flags_changed: bool = True
    enable_request: bool | None = None
    limbs: dict[str, LimbInputs] = field(
        default_factory=lambda: {side: LimbInputs() for side in SIDES}
    )


class Limb:
    """One emulated arm: its mode (Baxter's limbs switch modes each on its own), its hold
    angles and the torques its motors applied."""

    def __init__(self, side: Side, arm: Any, pose: Sequence[float]) -> None:
        self.side = side
        self.names = joint_names(side)
        self.arm = arm
        self.mode: Mode = "resting"
        self.hold = list(pose)
        self.torque_cmd = [0.0] * 7
        self.applied = [0.0] * 7
        self.gravity_on = True
        self.cuff_suppressed = False

    def step(
        self, inputs: LimbInputs, enable_request: bool | None, now: int
    ) -> tuple[list[float], list[float]]:
        """Mode changes and torques for one step (``inputs`` a copy taken under the lock);
        applies the torques, returns the angles and velocities before the step."""
        angles, rates = self.arm.state()
        q, qd = angles.tolist(), rates.tolist()
        if enable_request is True:
            self._switch("position", "enabled: holding the current angles", q)
        elif enable_request is False:
            self._switch("disabled", "motors off", q)
        if inputs.new_command and self.mode in ("position", "torque"):
            command_mode, command = inputs.command_mode, inputs.command
            if command_mode == JointCommand.TORQUE_MODE:
                self.torque_cmd = [command.get(name, 0.0) for name in self.names]
                if self.mode != "torque":
                    self._switch("torque", "TORQUE_MODE command", q, command_mode, command)
            else:
                hold = [command.get(name, q[i]) for i, name in enumerate(self.names)]
                if self.mode != "position":
                    self.hold = hold
                    self._switch("position", "POSITION_MODE command", q, command_mode, command)
                elif hold != self.hold:
                    self.hold = hold
                    emit("position_command", side=self.side, command_mode=command_mode,
                         names=list(command), command=list(command.values()))  # fmt: skip
        silence_s = (now - inputs.command_ns) / 1e9
        if self.mode == "torque" and silence_s > inputs.command_timeout_s:
            self._switch("position", "command_timeout", q, timeout_s=inputs.command_timeout_s,
                         silence_s=round(silence_s, 4))  # fmt: skip
        suppressed = now - inputs.gravity_suppressed_ns < SUPPRESSION_LAPSE_S * 1e9
        cuff_suppressed = now - inputs.cuff_suppressed_ns < SUPPRESSION_LAPSE_S * 1e9
        gravity_on = self.mode in ("position", "torque") and not suppressed
        if gravity_on != self.gravity_on:
            self.gravity_on = gravity_on
            emit("gravity_compensation", side=self.side, on=gravity_on)
        if cuff_suppressed != self.cuff_suppressed:
            self.cuff_suppressed = cuff_suppressed
            emit("cuff_interaction", side=self.side, suppressed=cuff_suppressed)
        if self.mode == "resting":
            return q, qd
        gravity = self.arm.gravity_torques(q).tolist()
        spring = [0.0, S1_SPRING_SHARE * gravity[1], 0.0, 0.0, 0.0, 0.0, 0.0]
        tau = self._motor_torques(q, qd, [g - k for g, k in zip(gravity, spring, strict=True)])
        damping = self.arm.damping.tolist()
        if self.mode == "disabled":
            damping = [d + limp for d, limp in zip(damping, LIMP_DAMPING, strict=True)]
        self.applied = tau
        self.arm.apply_torques(
            [t + k - d * v for t, k, d, v in zip(tau, spring, damping, qd, strict=True)]
        )
        return q, qd

    def _motor_torques(
        self, q: Sequence[float], qd: Sequence[float], compensation: Sequence[float]
    ) -> list[float]:
        """What the motors apply: the command (or the position hold) plus, unless suppressed,
        the gravity compensation the springs leave to them; clamped to the actuators' limits."""
        if self.mode == "disabled":
            return [0.0] * 7
        if self.mode == "torque":
            tau = list(self.torque_cmd)
        else:
            tau = [kp * (h - a) - kd * v
                   for kp, kd, h, a, v in zip(HOLD_KP, HOLD_KD, self.hold, q, qd, strict=True)]  # fmt: skip
        if self.gravity_on:
            tau = [t + g for t, g in zip(tau, compensation, strict=True)]
        return [max(-cap, min(cap, t)) for t, cap in zip(tau, EFFORT_LIMIT, strict=True)]

    def _switch(
        self, mode: Mode, reason: str, q: Sequence[float], command_mode: int | None = None,
        command: dict[str, float] | None = None, **extra: Any,
    ) -> None:  # fmt: skip
        if mode == "position" and command is None:
            self.hold = [float(a) for a in q]
        previous, self.mode = self.mode, mode
        fields: dict[str, Any] = {
            "side": self.side, "mode": mode, "previous": previous, "reason": reason, **extra
        }  # fmt: skip
        if mode == "position" and command is None:
            fields["hold"] = [round(a, 6) for a in self.hold]
        if command is not None:
            fields["command_mode"] = command_mode
            fields["names"] = list(command)
            fields["command"] = list(command.values())
        emit("mode", **fields)


class Emulator:
    """The physics loop (main thread) and the ROS callbacks that feed it."""

    def __init__(self, args: argparse.Namespace) -> None:
        from bioimp.arm import bullet
        from bioimp.arm.models import model

        self.args = args
        self.inputs = Inputs()
        self.client = bullet.connect()
        self.limbs: dict[str, Limb] = {}
        for side in args.arms:
            # Both URDFs hang from a fixed torso and carry no collision shapes (as in the sim's
            # two-arm world): one arm's motion does not load the other.
            arm = (
                bullet.load(self.client, tool=args.tool, q=args.start_pose)
                if side == "left"
                else bullet.load_model(self.client, model("baxter-right"), args.start_pose)
            )
            self.limbs[side] = Limb(side, arm, args.start_pose)
        owners = [limb for limb in self.limbs.values() if args.perturb_link in limb.arm.links]
        if not owners:
            raise ValueError(
                f"--perturb-link {args.perturb_link!r} is not a link of the emulated arms "
                f"({', '.join(self.limbs)}), e.g. {next(iter(self.limbs))}_lower_forearm"
            )
        self.perturbed = owners[0]
        self.perturbation = Perturbation(
            args.perturb_link, args.perturb_force, args.perturb_duration_s
        )
        self.perturbing = False
        self.perturb_until_ns = 0
        self.perturb_signals = self.perturbs_handled = 0
        self.button_signals = self.buttons_handled = 0
        self.steps = 0
        self.trace_torque: bool = args.trace_torque

    # --- ROS callbacks (rospy threads) ---------------------------------------------------

    def on_command(self, side: Side, msg: JointCommand) -> None:
        if len(msg.names) != len(msg.command) or not all(map(math.isfinite, msg.command)):
            emit("rejected_command", side=side,
                 why="names and command differ in length or not finite")  # fmt: skip
            return
        limb = self.limbs.get(side)
        if limb is None:
            emit("rejected_command", side=side,
                 why=f"the {side} arm is not emulated (start with --arms left,right)")  # fmt: skip
            return
        unknown = [n for n in msg.names if n not in limb.names]
        if unknown:
            emit("rejected_command", side=side, why=f"not joints of the {side} arm: {unknown}")
            return
        if msg.mode not in (JointCommand.POSITION_MODE, JointCommand.RAW_POSITION_MODE,
                            JointCommand.TORQUE_MODE):  # fmt: skip
            emit("rejected_command", side=side, why=f"mode {msg.mode} is not emulated")
            return
        if self.trace_torque and msg.mode == JointCommand.TORQUE_MODE:
            given = dict(zip(msg.names, msg.command, strict=True))
            emit("torque_command", side=side, t_ns=time.monotonic_ns(),
                 torque=[given.get(n) for n in limb.names])  # fmt: skip
        with self.inputs.lock:
            limb_inputs = self.inputs.limbs[side]
            limb_inputs.command_mode = msg.mode
            limb_inputs.command = dict(zip(msg.names, msg.command, strict=True))
            limb_inputs.command_ns = time.monotonic_ns()
            limb_inputs.new_command = True

    def on_command_timeout(self, side: Side, msg: Any) -> None:
        with self.inputs.lock:
            self.inputs.limbs[side].command_timeout_s = float(msg.data)
        emit("command_timeout", side=side, seconds=float(msg.data))

    def on_suppress_gravity(self, side: Side, _msg: Any) -> None:
        with self.inputs.lock:
            self.inputs.limbs[side].gravity_suppressed_ns = time.monotonic_ns()

    def on_suppress_cuff(self, side: Side, _msg: Any) -> None:
        with self.inputs.lock:
            self.inputs.limbs[side].cuff_suppressed_ns = time.monotonic_ns()

    def on_enable(self, msg: Any) -> None:
        with self.inputs.lock:
            flags = self.inputs.flags
            if flags.stopped:
                return  # a stopped robot ignores enable until it is reset
            if flags.enabled != bool(msg.data):
                flags.enabled = bool(msg.data)
                self.inputs.enable_request = flags.enabled
                self.inputs.flags_changed = True
                emit("enabled" if flags.enabled else "disabled", source="set_super_enable")

    def on_stop(self, _msg: Any) -> None:
        with self.inputs.lock:
            flags = self.inputs.flags
            first = not flags.stopped
            if first:
                flags.stopped, flags.enabled = True, False
                flags.estop_button = AssemblyState.ESTOP_BUTTON_UNKNOWN
                flags.estop_source = AssemblyState.ESTOP_SOURCE_UNKNOWN
                self.inputs.enable_request = False
                self.inputs.flags_changed = True
        if first:
            emit("super_stop")

    def on_reset(self, _msg: Any) -> None:
        with self.inputs.lock:
            flags = self.inputs.flags
            if flags.estop_button == AssemblyState.ESTOP_BUTTON_PRESSED:
                return  # Baxter refuses a reset while the button is pressed
            changed = flags.stopped or flags.error or flags.enabled or flags.estop_source
            if changed:
                self.inputs.flags = RobotFlags()
                self.inputs.enable_request = False
                self.inputs.flags_changed = True
        if changed:
            emit("super_reset")

    # --- signals ---------------------------------------------------------------------------

    # Signal handlers run on the main thread between two bytecodes, possibly while it holds
    # the inputs lock: they only count, and the physics loop acts on the counts.

    def on_perturb_signal(self, _signum: int, _frame: object) -> None:
        self.perturb_signals += 1

    def on_button_signal(self, _signum: int, _frame: object) -> None:
        self.button_signals += 1

    def _handle_signals(self, now: int) -> None:
        if self.perturb_signals != self.perturbs_handled:
            self.perturbs_handled = self.perturb_signals
            self.perturb_until_ns = now + int(self.perturbation.duration_s * 1e9)
        while self.buttons_handled != self.button_signals:
            self.buttons_handled += 1
            with self.inputs.lock:
                flags = self.inputs.flags
                if flags.estop_button == AssemblyState.ESTOP_BUTTON_PRESSED:
                    flags.estop_button = AssemblyState.ESTOP_BUTTON_RELEASED
                    event = "estop_button_released"
                else:
                    flags.stopped, flags.enabled = True, False
                    flags.estop_button = AssemblyState.ESTOP_BUTTON_PRESSED
                    flags.estop_source = AssemblyState.ESTOP_SOURCE_USER
                    self.inputs.enable_request = False
                    event = "estop_button_pressed"
                self.inputs.flags_changed = True
            emit(event)

    # --- physics loop ------------------------------------------------------------------

    def step(self, now: int) -> dict[str, tuple[list[float], list[float]]]:
        """One 1 ms physics step of both arms; each arm's angles and velocities before it."""
        self._handle_signals(now)
        inputs = self.inputs
        with inputs.lock:
            enable_request, inputs.enable_request = inputs.enable_request, None
            taken = {}
            for side in self.limbs:
                limb_inputs = inputs.limbs[side]
                taken[side] = replace(limb_inputs)
                limb_inputs.new_command = False
        states = {
            side: limb.step(taken[side], enable_request, now) for side, limb in self.limbs.items()
        }
        perturbing = now < self.perturb_until_ns
        if perturbing != self.perturbing:
            self.perturbing = perturbing
            p = self.perturbation
            emit("perturbation", active=perturbing, link=p.link, force=p.force)
        if all(limb.mode == "resting" for limb in self.limbs.values()):
            return states
        if perturbing and self.perturbed.mode != "resting":
            arm = self.perturbed.arm
            position, _ = arm.link_pose(self.perturbation.link)
            arm.apply_force(self.perturbation.link, self.perturbation.force, position)
        import pybullet as pb

        pb.stepSimulation(physicsClientId=self.client)
        self.steps += 1
        return states

    def efforts(self) -> dict[str, list[float]]:
        return {side: limb.applied for side, limb in self.limbs.items()}


class Schedule:
    """Wall-clock publishing at ``rate_hz``, whether or not the physics keeps up with 1 kHz."""

    def __init__(self, rate_hz: float) -> None:
        self.period_ns = int(1e9 / rate_hz)
        self.next_ns = 0

    def due(self, now: int) -> bool:
        if now < self.next_ns:
            return False
        # Late by more than a period: restart the grid rather than publish a burst.
        self.next_ns = max(self.next_ns + self.period_ns, now + self.period_ns // 2)
        return True


def joint_state_message(
    message_type: Any,
    stamp: Any,
    arms: Mapping[str, tuple[Sequence[float], Sequence[float]]],
    efforts: Mapping[str, Sequence[float]],
    still_pose: Sequence[float],
) -> Any:
    """Every joint of the robot: the emulated arms' from the physics, an arm not emulated
    standing still at ``still_pose``."""
    values = {name: (0.0, 0.0, 0.0) for name in ALL_JOINTS}
    values["torso_t0"] = (TORSO_T0, 0.0, 0.0)
    for side in SIDES:
        names = joint_names(side)
        if side not in arms:
            for name, angle in zip(names, still_pose, strict=True):
                values[name] = (float(angle), 0.0, 0.0)
            continue
        q, qd = arms[side]
        for i, name in enumerate(names):
            values[name] = (float(q[i]), float(qd[i]), float(efforts[side][i]))
    msg = message_type()
    msg.header.stamp = stamp
    msg.name = list(ALL_JOINTS)
    msg.position = [values[n][0] for n in ALL_JOINTS]
    msg.velocity = [values[n][1] for n in ALL_JOINTS]
    msg.effort = [values[n][2] for n in ALL_JOINTS]
    return msg


def run(args: argparse.Namespace) -> int:
    import rospy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool, Empty, Float64

    from bioimp.runtime.realtime import DeadlineTimer
    from bioimp.runtime.service import setup_logging

    from .cli import exit_quickly
    from .ros_link import init_node

    setup_logging(args.log_level, "emulator")
    if args.ros_master_uri:
        os.environ["ROS_MASTER_URI"] = args.ros_master_uri
    try:
        emulator = Emulator(args)
    except ValueError as exc:
        print(f"emulator: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def on_term(_signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_term)
    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGUSR1, emulator.on_perturb_signal)
    signal.signal(signal.SIGUSR2, emulator.on_button_signal)

    init_node("baxter_emulator")
    rospy.set_param("rethink/software_version", "1.2.0")
    states = rospy.Publisher("/robot/joint_states", JointState, queue_size=1, tcp_nodelay=True)
    robot_state = rospy.Publisher("/robot/state", AssemblyState, queue_size=1, latch=True)
    _subscribers = [  # referenced for the node's lifetime
        rospy.Subscriber("/robot/set_super_enable", Bool, emulator.on_enable),
        rospy.Subscriber("/robot/set_super_stop", Empty, emulator.on_stop),
        rospy.Subscriber("/robot/set_super_reset", Empty, emulator.on_reset),
    ]
    for side in SIDES:  # both limbs' topics, as on Baxter (an arm not emulated refuses commands)
        limb = f"/robot/limb/{side}"
        _subscribers += [
            rospy.Subscriber(f"{limb}/joint_command", JointCommand,
                             partial(emulator.on_command, side), queue_size=1, tcp_nodelay=True),
            rospy.Subscriber(f"{limb}/joint_command_timeout", Float64,
                             partial(emulator.on_command_timeout, side)),
            rospy.Subscriber(f"{limb}/suppress_gravity_compensation", Empty,
                             partial(emulator.on_suppress_gravity, side)),
            rospy.Subscriber(f"{limb}/suppress_cuff_interaction", Empty,
                             partial(emulator.on_suppress_cuff, side)),
    ]  # fmt: skip
    if args.start_enabled:
        emulator.on_enable(Bool(True))
    emit("ready", names=list(ALL_JOINTS), arms=list(emulator.limbs),
         joint_state_rate=args.joint_state_rate_hz,
         master=os.environ.get("ROS_MASTER_URI", ""), pid=os.getpid())  # fmt: skip

    # No spinning before each deadline: the emulator shares the machine with what it serves.
    timer = DeadlineTimer(0.001, spin_s=0.0)
    state_schedule = Schedule(args.joint_state_rate_hz)
    robot_schedule = Schedule(args.robot_state_rate_hz)
    try:
        while not stop.is_set():
            timer.wait()
            now = time.monotonic_ns()
            arms = emulator.step(now)
            if state_schedule.due(now):
                states.publish(
                    joint_state_message(
                        JointState, rospy.Time.now(), arms, emulator.efforts(), args.start_pose
                    )
                )
            with emulator.inputs.lock:
                changed, emulator.inputs.flags_changed = emulator.inputs.flags_changed, False
                flags = emulator.inputs.flags.message()
            if robot_schedule.due(now) or changed:
                robot_state.publish(flags)
    finally:
        rospy.signal_shutdown("emulator stopping")  # unregisters every topic
        emit("stopped", steps=emulator.steps, missed_ticks=timer.missed)
        exit_quickly()
    return 0


def _vector(text: str) -> tuple[float, float, float]:
    parts = [float(v) for v in text.split(",")]
    if len(parts) != 3 or not all(map(math.isfinite, parts)):
        raise argparse.ArgumentTypeError(f"{text!r}: need three finite numbers X,Y,Z")
    return parts[0], parts[1], parts[2]


def _arms(text: str) -> tuple[Side, ...]:
    sides = tuple(part.strip() for part in text.split(","))
    if not sides or not set(sides) <= set(SIDES) or len(set(sides)) != len(sides):
        raise argparse.ArgumentTypeError(f"{text!r}: left, right or left,right")
    return tuple(side for side in SIDES if side in sides)  # type: ignore[misc]


def _pose(text: str) -> tuple[float, ...]:
    if text == "neutral":
        return NEUTRAL_POSE
    parts = tuple(float(v) for v in text.split(","))
    if len(parts) != 7:
        raise argparse.ArgumentTypeError(f"{text!r}: need 'neutral' or seven angles S0..W2")
    return parts


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m services.baxter_gateway.emulator",
        description=(__doc__ or "").strip(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--ros-master-uri",
        metavar="URI",
        help="ROS master to register with (default $ROS_MASTER_URI)",
    )
    parser.add_argument(
        "--joint-state-rate-hz",
        "--joint-state-rate",  # the old spelling
        type=float,
        default=100.0,
        metavar="HZ",
        help="/robot/joint_states rate (default 100, Baxter's SDK default)",
    )
    parser.add_argument(
        "--robot-state-rate-hz",
        "--robot-state-rate",  # the old spelling
        type=float,
        default=10.0,
        metavar="HZ",
        help="/robot/state rate besides every change (default 10)",
    )
    parser.add_argument(
        "--arms",
        type=_arms,
        default=SIDES,
        metavar="SIDES",
        help="the arms the physics moves: left,right (default), left or right; the other "
        "is reported standing still at the start pose and refuses commands",
    )
    parser.add_argument(
        "--tool",
        choices=["none", "gripper", "saw"],
        default="gripper",
        help="what the left hand carries (default gripper, Baxter's electric one); the "
        "right arm is the URDF's, without gripper",
    )
    parser.add_argument(
        "--start-pose",
        type=_pose,
        default=NEUTRAL_POSE,
        metavar="POSE",
        help="'neutral' (default) or seven comma-separated angles S0..W2, rad, for both "
        "arms (the same angles mirror the pose)",
    )
    parser.add_argument(
        "--start-enabled",
        action="store_true",
        help="start enabled, holding the start pose (a booted Baxter starts "
        "disabled; the gateway enables it)",
    )
    parser.add_argument(
        "--perturb-link",
        default="left_lower_forearm",
        help="link the SIGUSR1 perturbation pushes, on either emulated arm (default "
        "left_lower_forearm; right_lower_forearm pushes the right arm)",
    )
    parser.add_argument(
        "--perturb-force",
        type=_vector,
        default=(0.0, 0.0, -40.0),
        metavar="X,Y,Z",
        help="its world-frame force, N (default 0,0,-40)",
    )
    parser.add_argument(
        "--perturb-duration-s",
        "--perturb-duration",  # the old spelling
        type=float,
        default=2.0,
        metavar="S",
        help="how long it pushes, s (default 2)",
    )
    parser.add_argument(
        "--trace-torque",
        action="store_true",
        help="print every TORQUE_MODE command as a torque_command event (side; t_ns: "
        "arrival, monotonic; torque: S0..W2, null for a joint not in it)",
    )
    parser.add_argument("--log-level", choices=get_args(LogLevel), default="info")
    return parser  # fmt: skip


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    for rate in (args.joint_state_rate_hz, args.robot_state_rate_hz):
        if not 0.0 < rate <= 1000.0:
            print("rates must be in (0, 1000] Hz: the physics runs at 1 kHz", file=sys.stderr)
            return 2
    try:
        import rospy  # noqa: F401
    except ImportError as exc:
        print(f"the emulator needs rospy ({exc}); see docs/gateway.md", file=sys.stderr)
        return 3
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
