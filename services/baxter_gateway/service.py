"""The gateway process: a real Baxter (ROS 1) behind the Zenoh contract the simulator serves.

One arm (``--side``, one robot id) or both (``--robots baxter-left,baxter-right``): each arm
is a ``Gateway`` (its robot id, shell, limits, watchdog, e-stop latch, /robot/limb/<side>/
topics); the robot's own topics and sequences are one ``Baxter`` they share.

Threads:

- rospy's receive threads: /robot/joint_states (the whole robot in one message) is mapped by
  name to each arm's JointState (S0..W2) and published on Zenoh at once, at the robot's rate;
  /robot/state updates the robot's flags and turns a stop asserted on the robot into an
  EStop on each arm's key.
- Zenoh's receive thread (through each arm's robot-side shell, services/robot_side): each
  JointCommand is decoded, checked and saturated to the arm's SafetyLimits under its
  ``Gateway.lock``, then published on /robot/limb/<side>/joint_command (TORQUE_MODE) in the
  same callback, outside the lock. No lock is ever held across ROS I/O: a publish that stalls
  must not stall the watchdog or the exit. The e-stop's stop and the exit hold wait (on the
  lock's condition) until no torque is being published, so nothing is forwarded after either.
- The shells' query threads (limits, e-stop) and status threads (RobotStatus once per second;
  this backend also asks the ROS master if it is there).
- A robot-actions thread: the SDK's stop / reset / enable sequences (publish at 100 Hz until
  /robot/state confirms, bounded), so no callback ever waits on the robot.
- The main thread: each arm's command watchdog, suppress topics while commanding, health.

Safe mode is "stop forwarding": Baxter's own command timeout (set from command_timeout_s)
then drops the arm out of torque mode into holding its current angles. Over-speed does not
wait for the timeout: the gateway commands the hold itself. Baxter's stop is the robot's, not
an arm's: an e-stop on either arm stops both (the other arm latches on seeing the robot
stopped), and the robot is reset and enabled only once no arm's e-stop is latched.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any, Final, Literal

from bioimp.arm.models import model
from bioimp.runtime import bus
from bioimp.runtime.bus import CONTROL, SAFETY
from schemas import keys
from schemas.description import RobotDescription
from schemas.messages import ErrorReply, EStop, JointCommand, JointState, SafetyLimits
from schemas.robot import Side, joint_names
from schemas.status import RobotBackend, RobotMode
from services.robot_side import RobotShell
from services.robot_side.forwarding import Forwarding
from services.robot_side.limits import overspeed

from .baxter_msgs import ESTOP_BUTTON_NAMES, ESTOP_SOURCE_NAMES, AssemblyState
from .bridge import ArmIndex, ArmSample
from .settings import GatewaySettings

log = logging.getLogger("bioimp.gateway")

WATCHDOG_PERIOD_S = 0.002
"""Main loop period: the watchdog trips at most this much after command_timeout_s."""
GRAVITY_SUPPRESS_PERIOD_S = 0.05
"""20 Hz: Baxter wants > 5 Hz (its suppression lapses after 0.2 s); 4x margin for jitter."""
CUFF_SUPPRESS_PERIOD_S = 0.01
"""100 Hz, once per robot state cycle: the SDK example sends it every control cycle and the
robot's lapse time for it is not documented."""
ROBOT_ACTION_RATE_S = 0.01
"""baxter_interface repeats stop/reset/enable at 100 Hz until /robot/state confirms."""
STOP_TIMEOUT_S, RESET_TIMEOUT_S, ENABLE_TIMEOUT_S = 3.0, 3.0, 2.0
"""baxter_interface's bounds for stop(), reset() and enable()."""
EXIT_COMMAND_TIMEOUT_S = 0.2
"""Baxter's default command timeout, restored on exit (like exit_control_mode)."""
EXIT_FLUSH_S = 0.1
"""rospy writes queued messages from its own threads: time for the exit commands to go out."""
QUIET_WAIT_S = 1.0
"""Longest wait for a torque publish in progress before the exit hold goes out anyway."""


def describe_stop(state: AssemblyState) -> str:
    return (
        f"Baxter reports stopped (e-stop button {ESTOP_BUTTON_NAMES.get(state.estop_button, '?')}, "
        f"source {ESTOP_SOURCE_NAMES.get(state.estop_source, '?')})"
    )


class RobotActions:
    """Runs the SDK's stop / reset-then-enable / enable sequences on a thread of their own.

    A newer request supersedes the running one (an e-stop aborts a reset in progress).
    """

    def __init__(self, stop: threading.Event) -> None:
        self._stop = stop
        self._cond = threading.Condition()
        self._wanted: str | None = None
        self._generation = 0
        self.link: Any = None
        self.robot: Callable[[], AssemblyState | None] = lambda: None
        self.quiet: Callable[[], None] = lambda: None
        """Returns once no torque command is being published (the stop goes after it)."""
        self._thread = threading.Thread(target=self._run, name="robot-actions", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def request(self, action: Literal["stop", "reset_enable", "enable"]) -> None:
        with self._cond:
            self._wanted = action
            self._generation += 1
            self._cond.notify()

    def wake(self) -> None:
        with self._cond:
            self._cond.notify_all()

    def _run(self) -> None:
        while not self._stop.is_set():
            with self._cond:
                self._cond.wait_for(lambda: self._wanted is not None or self._stop.is_set())
                action, generation = self._wanted, self._generation
                self._wanted = None
            if action is None:
                continue
            try:
                self._perform(action, generation)
            except Exception:
                log.exception("robot action %s failed", action)

    def _repeat(
        self, what: str, send: Callable[[], None], done: Callable[[AssemblyState], bool],
        timeout_s: float, generation: int,
    ) -> bool:  # fmt: skip
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            state = self.robot()
            if state is not None and done(state):
                return True
            if self._stop.is_set() or generation != self._generation:
                return False
            send()
            self._stop.wait(ROBOT_ACTION_RATE_S)
        log.error("%s: Baxter did not confirm within %.1f s", what, timeout_s)
        return False

    def _perform(self, action: str, generation: int) -> None:
        link = self.link
        if action == "stop":
            self.quiet()
            self._repeat("stop", link.super_stop, lambda s: s.stopped, STOP_TIMEOUT_S, generation)
            return
        if action == "reset_enable":

            def clear(s: AssemblyState) -> bool:
                return not (s.stopped or s.error or s.estop_button or s.estop_source)

            if not self._repeat("reset", link.super_reset, clear, RESET_TIMEOUT_S, generation):
                return
        if self._repeat(
            "enable", lambda: link.set_enabled(True), lambda s: s.enabled, ENABLE_TIMEOUT_S,
            generation,
        ):  # fmt: skip
            log.info("Baxter enabled (holding its current angles in position mode)")


class Baxter:
    """What the robot has once for both arms: /robot/joint_states and /robot/state, the stop /
    reset / enable sequences, and the rule that orders them against the arms' e-stop latches."""

    def __init__(self, stop: threading.Event) -> None:
        self.limbs: list[Gateway] = []
        self.state: AssemblyState | None = None
        self.actions = RobotActions(stop)
        self.actions.robot = lambda: self.state
        self.actions.quiet = self.wait_quiet
        self._requests = threading.Lock()
        """Orders a reset's look at the latches against an arm's stop request: an arm latched
        after the look requests its stop after the reset, which it then supersedes."""

    def attach(self, link: Any) -> None:
        self.actions.link = link
        for limb in self.limbs:
            limb.attach(link.limbs[limb.side])
        self.actions.start()

    def on_ros_joint_state(self, msg: Any) -> None:
        for limb in self.limbs:
            limb.on_ros_joint_state(msg)

    def on_ros_robot_state(self, state: AssemblyState) -> None:
        self.state = state
        # An arm that sees Baxter stop says why when another arm's e-stop stopped it.
        latched = [(limb.robot_id, limb.estop()[1]) for limb in self.limbs] if state.stopped else []
        for limb in self.limbs:
            cause = next(
                (f"after {robot}'s e-stop ({why})" for robot, why in latched
                 if why and robot != limb.robot_id),
                None,
            )  # fmt: skip
            limb.on_ros_robot_state(state, cause)

    def wait_quiet(self) -> None:
        for limb in self.limbs:
            limb.wait_quiet()

    def stop_robot(self) -> None:
        with self._requests:
            self.actions.request("stop")

    def reset_robot(self, source: str) -> None:
        """Reset and enable Baxter, unless another arm's e-stop still holds it stopped."""
        with self._requests:
            latched = [limb.robot_id for limb in self.limbs if limb.estop()[0]]
            if latched:
                log.warning(
                    "e-stop reset by %s: Baxter stays stopped while %s is e-stopped (its stop "
                    "is the whole robot's); reset that too",
                    source,
                    " and ".join(latched),
                )
                return
            self.actions.request("reset_enable")

    def enable_if_disabled(self) -> None:
        """At start: a disabled (not stopped) robot is enabled unless an arm is latched."""
        with self._requests:
            state = self.state  # a stopped robot was latched by on_ros_robot_state
            latched = any(limb.estop()[0] for limb in self.limbs)
            # Latched at start: enabling would supersede the stop RobotActions is sending.
            if state is not None and not state.stopped and not state.enabled and not latched:
                log.info("Baxter is disabled: enabling it")
                self.actions.request("enable")


class Gateway:
    """One arm: the backend of its robot-side shell (safety layer 2) over Baxter's ROS
    interface."""

    backend: Final[RobotBackend] = "gateway"

    def __init__(
        self,
        settings: GatewaySettings,
        side: Side,
        robot_id: str,
        node: bus.Node,
        baxter: Baxter,
    ) -> None:
        self.settings = settings
        self.side, self.robot_id, self.baxter = side, robot_id, baxter
        self.names = joint_names(side)
        # Baxter's own gravity model runs unless the gateway suppresses it.
        self._description = model(f"baxter-{side}").description(
            gravity_compensated=not settings.suppress_gravity_compensation
        )
        self.index = ArmIndex(side)
        self.lock = threading.Lock()
        self._quiet = threading.Condition(self.lock)
        self._publishing = 0
        """Torque commands decided under the lock and being published outside it."""
        self.limits = SafetyLimits()
        self.mode: RobotMode = "safe"
        self.estop_reason = ""
        self.estop_source = ""
        self.closing = False
        self.robot: AssemblyState | None = None
        self.sample: ArmSample | None = None
        self.sample_ns = 0
        self.book = Forwarding(1.0 / settings.state_rate_hint_hz, len(self.names))
        self.link: Any = None
        """This arm's LimbLink once ROS is up."""
        self.state_pub = node.publisher(keys.joint_state(robot_id), JointState, CONTROL)
        self.estop_pub = node.publisher(keys.estop(robot_id), EStop, SAFETY)
        self.shell = RobotShell(node, robot_id, self, fine_labels=False)
        self.rejects = self.shell.rejects
        self.answers = self.shell.answers
        self._ros_connected = False
        self._rate_from = (0, time.monotonic())
        self._warned_rate = False
        self._declared = False
        self._next_gravity_ns = self._next_cuff_ns = 0

    def attach(self, link: Any) -> None:
        self.link = link
        link.set_command_timeout(self.limits.command_timeout_s)

    # --- ROS side ------------------------------------------------------------------------

    def on_ros_joint_state(self, msg: Any) -> None:
        sample = self.index.extract(msg.name, msg.position, msg.velocity, msg.effort)
        if isinstance(sample, str):
            self.rejects.reject(f"ros_{sample}", f"/robot/joint_states: names {list(msg.name)}")
            return
        now = time.monotonic_ns()
        hold = False
        with self.lock:
            seq = self.state_pub.next_seq()
            self.sample, self.sample_ns = sample, now
            fast = self.book.state_in(seq, now, sample.velocity, self.limits, self.mode == "torque")
            if fast is not None:
                self._enter_safe(f"{self.names[fast]} over velocity_max: holding position")
                self._quiet.wait_for(lambda: self._publishing == 0, QUIET_WAIT_S)
                hold = True
        if hold:  # after the last torque published, outside the lock
            self.link.hold(self.names, sample.position)
        stamp_ns = time.time_ns()
        self.answers.published(seq, stamp_ns)
        self.book.state_out(
            stamp_ns, msg.header.stamp.secs * 1_000_000_000 + msg.header.stamp.nsecs
        )
        self.state_pub.put(
            JointState(
                seq=seq,
                stamp_ns=stamp_ns,
                name=list(self.names),
                position=list(sample.position),
                velocity=list(sample.velocity),
                effort=list(sample.effort),
            )
        )

    def on_ros_robot_state(self, state: AssemblyState, cause: str | None = None) -> None:
        """``cause``: another arm's latched e-stop, when that is why Baxter is stopped."""
        reason = describe_stop(state) + (f", {cause}" if cause else "")
        with self.lock:
            before, self.robot = self.robot, state
            if before is not None and before.enabled and not state.enabled and not state.stopped:
                if self.mode == "torque":
                    self._enter_safe("Baxter disabled its motors")
                log.warning(
                    "Baxter is disabled; send an e-stop reset to re-enable it (%s)", self.robot_id
                )
            newly_stopped = state.stopped and (before is None or not before.stopped)
            raise_estop = newly_stopped and self.mode != "estop"
            if raise_estop:
                self._latch(reason, "baxter")
        if raise_estop:
            # Tell every other layer: the controller must stop commanding too.
            self.estop_pub.put(
                EStop(
                    seq=self.estop_pub.next_seq(),
                    stamp_ns=time.time_ns(),
                    engaged=True,
                    reason=reason[:200],
                    source="gateway",
                )
            )

    # --- Zenoh side ----------------------------------------------------------------------

    def apply(self, command: JointCommand) -> str | None:
        """Forward ``command`` saturated, or say why not (Zenoh's thread, via the shell)."""
        now = time.monotonic_ns()
        with self.lock:
            reason = self._refusal(command, now)
            if reason is not None:
                return reason
            assert self.sample is not None
            torque = self.mode == "torque"
            efforts, acted = self.book.saturated(
                command.effort, self.limits, self.sample.position, now, torque
            )
            self.book.sent(efforts, acted, now)
            if not torque:
                log.info("forwarding torque commands (TORQUE_MODE on %s)", self.side)
                self.mode = "torque"
            self._publishing += 1
        try:
            self.link.torques(self.names, efforts)
        finally:
            with self.lock:
                self._publishing -= 1
                self._quiet.notify_all()
        return None

    def wait_quiet(self) -> None:
        """Until no torque command is being published (bounded by QUIET_WAIT_S)."""
        with self.lock:
            self._quiet.wait_for(lambda: self._publishing == 0, QUIET_WAIT_S)

    def _refusal(self, command: JointCommand, now: int) -> str | None:
        """Why ``command`` must not reach the motors, or None. Caller holds the lock."""
        first = self.book.refusal(
            command.state_seq, now, self.limits, closing=self.closing, estop=self.mode == "estop"
        )
        if first is not None:
            return first
        fresh_s = self.book.fresh_s(self.limits)
        if self.robot is None or not self.robot.enabled or self.robot.stopped:
            return "robot_disabled"
        if self.sample is None or now - self.sample_ns > fresh_s * 1e9:
            return "no_fresh_robot_state"
        if overspeed(self.sample.velocity, self.limits) is not None:
            return "overspeed"
        return None

    def engage(self, reason: str, source: str) -> None:
        with self.lock:
            if self.mode == "estop":
                return
            self._latch(reason, source)
        self.baxter.stop_robot()

    def reset(self, source: str) -> ErrorReply | None:
        with self.lock:
            robot = self.robot
            if robot is not None and robot.estop_button == AssemblyState.ESTOP_BUTTON_PRESSED:
                return ErrorReply(
                    error="refused",
                    detail="Baxter's e-stop button is pressed: release it (twist) first",
                    side="robot",
                )
            if self.mode == "estop":
                log.warning(
                    "e-stop reset by %s: resetting and enabling Baxter; safe until commanded",
                    source,
                )
            self.mode = "safe"
            self.estop_reason = self.estop_source = ""
        self.baxter.reset_robot(source)
        return None

    def _latch(self, reason: str, source: str) -> None:
        self.mode = "estop"
        self.estop_reason, self.estop_source = reason[:200], source[:64]
        log.warning("E-STOP latched on %s (%s): %s", self.robot_id, source, reason)

    def _enter_safe(self, why: str) -> None:
        self.mode = "safe"
        log.warning("safe mode (%s): %s; Baxter holds its angles", self.robot_id, why)

    def limits_in_force(self) -> SafetyLimits:
        with self.lock:
            return self.limits

    def description(self) -> RobotDescription:
        return self._description

    def set_limits(self, limits: SafetyLimits) -> int:
        with self.lock:
            self.limits = limits
            link = self.link
            applied = self.book.stamps.last_seq + 1
        if link is not None:  # else attach() sends it once ROS is up
            link.set_command_timeout(limits.command_timeout_s)
        return applied

    def estop(self) -> tuple[bool, str, str]:
        with self.lock:
            return self.mode == "estop", self.estop_reason, self.estop_source

    # --- main loop -----------------------------------------------------------------------

    def watchdog(self, now: int) -> bool:
        """Trip into safe mode on command silence or stale robot state; True while commanding."""
        with self.lock:
            if self.mode != "torque":
                return False
            if self.book.watchdog.expired(now, self.limits.command_timeout_s * 1e9):
                self._enter_safe(
                    f"no command for {self.limits.command_timeout_s * 1e3:.0f} ms, stopped forwarding"
                )
                return False
            if now - self.sample_ns > self.book.fresh_s(self.limits) * 1e9:
                self._enter_safe("no /robot/joint_states, stopped forwarding")
                return False
            return True

    def tick(self, now: int) -> None:
        """The main loop's turn for this arm: watchdog, suppress topics, health once ready."""
        commanding = self.watchdog(now)
        link, suppress = self.link, self.settings.suppress_gravity_compensation
        if commanding and suppress and now >= self._next_gravity_ns:
            link.suppress_gravity_compensation()
            self._next_gravity_ns = now + int(GRAVITY_SUPPRESS_PERIOD_S * 1e9)
        if commanding and now >= self._next_cuff_ns:
            link.suppress_cuff_interaction()
            self._next_cuff_ns = now + int(CUFF_SUPPRESS_PERIOD_S * 1e9)
        if not self._declared and self.sample is not None:
            self._declared = True
            self.shell.ready()
            log.info("%s joint states arriving: health/robot declared", self.robot_id)

    def leave_torque_mode(self) -> None:
        """Like baxter_interface's exit_control_mode: timeout back to 0.2 s, hold the angles."""
        with self.lock:
            self.closing = True
            self.mode = "safe" if self.mode == "torque" else self.mode
            self._quiet.wait_for(lambda: self._publishing == 0, QUIET_WAIT_S)
            sample = self.sample
        self.link.set_command_timeout(EXIT_COMMAND_TIMEOUT_S)
        if sample is not None:
            self.link.hold(self.names, sample.position)

    def status(self, final: bool) -> dict[str, Any]:
        from .ros_link import master_reachable

        if not final:  # the last status, on exit, does not wait for the master
            self._ros_connected = master_reachable(self.settings.ros_master_uri)
            self._warn_rate()
        with self.lock:
            commanding = self.mode == "torque"
            return {
                "clock": "robot",
                "mode": self.mode,
                "gravity_compensation": not (
                    commanding and self.settings.suppress_gravity_compensation
                ),
                **self.book.counters(),
                "limits_revision": self.limits.revision,
                "robot_enabled": None if self.robot is None else bool(self.robot.enabled),
                "ros_connected": self._ros_connected,
            }

    def _warn_rate(self) -> None:
        """Once: the robot's state rate is far from --state-rate-hint-hz (the rate limit and the
        freshness bound assume it)."""
        (last_steps, last_t), now, steps = self._rate_from, time.monotonic(), self.book.steps
        self._rate_from = (steps, now)
        rate = (steps - last_steps) / (now - last_t)
        hint = self.settings.state_rate_hint_hz
        if steps and not self._warned_rate and abs(rate - hint) > 0.25 * hint:
            log.warning(
                "/robot/joint_states arrives at %.0f Hz, not the %.0f Hz of --state-rate-hint-hz",
                rate,
                hint,
            )
            self._warned_rate = True


def main(settings: GatewaySettings, stop: threading.Event) -> int:
    from .ros_link import BaxterLink, wait_for_master

    with bus.Node.open(settings, stop=stop) as node:
        baxter = Baxter(stop)
        baxter.limbs = [
            Gateway(settings, side, robot_id, node, baxter) for side, robot_id in settings.limbs
        ]
        # Started under an engaged e-stop: latched, and Baxter is stopped once ROS is up.
        for limb in baxter.limbs:
            limb.shell.start()
            limb.shell.publish_status()
        if not wait_for_master(settings.ros_master_uri, stop):
            return 0
        link = BaxterLink(
            [limb.side for limb in baxter.limbs],
            settings.ros_master_uri,
            settings.node_name,
            baxter.on_ros_joint_state,
            baxter.on_ros_robot_state,
        )
        baxter.attach(link)
        for limb in baxter.limbs:
            log.info(
                "gateway ready: %s arm of the Baxter at %s <-> Zenoh %s",
                limb.side,
                settings.ros_master_uri,
                keys.joint_state(limb.robot_id).rsplit("/", 1)[0],
            )
        try:
            _run(baxter, stop)
        finally:
            for limb in baxter.limbs:
                limb.leave_torque_mode()
            time.sleep(EXIT_FLUSH_S)
            link.shutdown()
            baxter.actions.wake()
    return 0


def _run(baxter: Baxter, stop: threading.Event) -> None:
    enable_checked = False
    while not stop.wait(WATCHDOG_PERIOD_S):
        now = time.monotonic_ns()
        for limb in baxter.limbs:
            limb.tick(now)
        if not enable_checked and baxter.state is not None:
            enable_checked = True
            baxter.enable_if_disabled()
