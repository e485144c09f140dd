"""The gateway process: a real Baxter (ROS 1) behind the Zenoh contract the simulator serves.

Threads:

- rospy's receive threads: /robot/joint_states is mapped by name to a JointState (S0..W2) and
  published on Zenoh at once, at the robot's rate; /robot/state updates the robot's flags
  and turns a stop asserted on the robot into an EStop on Zenoh.
- Zenoh's receive thread: each JointCommand is checked, saturated to the SafetyLimits and
  published on /robot/limb/<side>/joint_command (TORQUE_MODE) in the same callback, under
  the lock that e-stop and shutdown take, so nothing is forwarded after either.
- The query threads of ``bus.serve``: limits and e-stop queryables.
- A robot-actions thread: the SDK's stop / reset / enable sequences (publish at 100 Hz until
  /robot/state confirms, bounded), so no callback ever waits on the robot.
- The main thread: the command watchdog, the suppress topics while commanding, health.
- A status thread: RobotStatus once per second (it also asks the ROS master if it is there).

Safe mode is "stop forwarding": Baxter's own command timeout (set from command_timeout_s)
then drops it out of torque mode into holding its current angles. Over-speed does not wait
for the timeout: the gateway commands the hold itself.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any, Literal

import zenoh

from bioimp.runtime import bus
from bioimp.runtime.bus import CONTROL, SAFETY, STATUS, Publisher
from bioimp.runtime.estop import latched_at_startup, serve_estop, subscribe_engage
from bioimp.runtime.rejects import RejectCounter
from bioimp.runtime.timing import AnsweredShare, AnswerLatency, Window
from schemas import keys
from schemas.messages import (
    Ack,
    ErrorReply,
    EStop,
    EStopReport,
    JointCommand,
    JointState,
    LimitsReport,
    SafetyLimits,
)
from schemas.robot import N_JOINTS, joint_names
from schemas.status import RobotStatus

from .baxter_msgs import ESTOP_BUTTON_NAMES, ESTOP_SOURCE_NAMES, AssemblyState
from .bridge import ArmIndex, ArmSample, StateStamps, overspeed, saturate
from .settings import GatewaySettings

log = logging.getLogger("bioimp.gateway")

Mode = Literal["torque", "safe", "estop"]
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


class Gateway:
    """The robot side of the contract (safety layer 2) over Baxter's ROS interface."""

    def __init__(self, settings: GatewaySettings, session: zenoh.Session, stop: threading.Event):
        self.settings = settings
        self.names = joint_names(settings.side)
        self.index = ArmIndex(settings.side)
        self.rejects = RejectCounter("gateway")
        self.lock = threading.Lock()
        self.limits = SafetyLimits()
        self.mode: Mode = "safe"
        self.estop_reason = ""
        self.estop_source = ""
        self.closing = False
        self.robot: AssemblyState | None = None
        self.sample: ArmSample | None = None
        self.sample_ns = 0
        self.last_command_ns = 0
        self.last_efforts = [0.0] * N_JOINTS
        """The torques forwarded last (in torque mode): the reference of the rate limit."""
        self.stamps = StateStamps()
        self.steps = 0
        self.forwarded = 0
        self.forwarded_since_state = True
        self.missed_commands = 0
        self.watchdog_trips = 0
        self.limit_ticks: dict[str, int] = {}
        self.state_delay = Window()
        self.answers = AnswerLatency()
        self.answered = AnsweredShare()
        self.link: Any = None
        self.actions = RobotActions(stop)
        self.actions.robot = lambda: self.robot
        self.state_pub = Publisher(session, keys.joint_state(settings.robot), JointState, CONTROL)
        self.estop_pub = Publisher(session, keys.estop(settings.robot), EStop, SAFETY)

    def attach(self, link: Any) -> None:
        self.link = link
        self.actions.link = link
        link.set_command_timeout(self.limits.command_timeout_s)
        self.actions.start()

    # --- ROS side ------------------------------------------------------------------------

    def on_ros_joint_state(self, msg: Any) -> None:
        sample = self.index.extract(msg.name, msg.position, msg.velocity, msg.effort)
        if isinstance(sample, str):
            self.rejects.reject(f"ros_{sample}", f"/robot/joint_states: names {list(msg.name)}")
            return
        now = time.monotonic_ns()
        with self.lock:
            seq = self.state_pub.next_seq()
            self.sample, self.sample_ns = sample, now
            self.stamps.record(seq, now)
            self.steps += 1
            if self.mode == "torque" and not self.forwarded_since_state:
                self.missed_commands += 1
            self.forwarded_since_state = False
            fast = overspeed(sample.velocity, self.limits)
            if fast is not None and self.mode == "torque":
                self.limit_ticks["velocity"] = self.limit_ticks.get("velocity", 0) + 1
                self._enter_safe(f"{self.names[fast]} over velocity_max: holding position")
                self.link.hold(self.names, sample.position)
        stamp_ns = time.time_ns()
        self.answers.published(seq, stamp_ns)
        header_ns = msg.header.stamp.secs * 1_000_000_000 + msg.header.stamp.nsecs
        if header_ns > 0:
            self.state_delay.add(max(stamp_ns - header_ns, 0))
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

    def on_ros_robot_state(self, state: AssemblyState) -> None:
        with self.lock:
            before, self.robot = self.robot, state
            if before is not None and before.enabled and not state.enabled and not state.stopped:
                if self.mode == "torque":
                    self._enter_safe("Baxter disabled its motors")
                log.warning("Baxter is disabled; send an e-stop reset to re-enable it")
            newly_stopped = state.stopped and (before is None or not before.stopped)
            raise_estop = newly_stopped and self.mode != "estop"
            if raise_estop:
                self._latch(describe_stop(state), "baxter")
        if raise_estop:
            # Tell every other layer: the controller must stop commanding too.
            self.estop_pub.put(
                EStop(
                    seq=self.estop_pub.next_seq(),
                    stamp_ns=time.time_ns(),
                    engaged=True,
                    reason=describe_stop(state),
                    source="gateway",
                )
            )

    # --- Zenoh side ----------------------------------------------------------------------

    def on_command(self, command: JointCommand, _sample: object = None) -> None:
        arrived_ns = time.time_ns()
        now = time.monotonic_ns()
        with self.lock:
            reason = self._refusal(command, now)
            if reason is not None:
                self.rejects.reject(reason, f"command for state {command.state_seq}")
                return
            assert self.sample is not None
            if self.mode == "torque":
                previous, elapsed_s = self.last_efforts, (now - self.last_command_ns) / 1e9
            else:  # entering torque mode: from zero torque, one state period ago
                previous, elapsed_s = [0.0] * N_JOINTS, 1.0 / self.settings.state_rate_hint
            efforts, acted = saturate(
                command.effort, self.limits, self.sample.position, previous, elapsed_s
            )
            self.last_efforts = efforts
            for kind in acted:
                self.limit_ticks[kind] = self.limit_ticks.get(kind, 0) + 1
            if self.mode != "torque":
                log.info("forwarding torque commands (TORQUE_MODE on %s)", self.names[0][:-3])
                self.mode = "torque"
            self.last_command_ns = now
            self.forwarded += 1
            self.forwarded_since_state = True
            self.answers.answered(command.state_seq, arrived_ns)
            self.link.torques(self.names, efforts)

    def _refusal(self, command: JointCommand, now: int) -> str | None:
        """Why ``command`` must not reach the motors, or None. Caller holds the lock."""
        if self.closing:
            return "shutting_down"
        if self.mode == "estop":
            return "estop_latched"
        age = self.stamps.age_s(command.state_seq, now)
        if age is None:
            return "unknown_state"
        fresh_s = self._state_fresh_s()
        if age > fresh_s:
            return "stale_state"
        if self.robot is None or not self.robot.enabled or self.robot.stopped:
            return "robot_disabled"
        if self.sample is None or now - self.sample_ns > fresh_s * 1e9:
            return "no_fresh_robot_state"
        if overspeed(self.sample.velocity, self.limits) is not None:
            return "overspeed"
        return None

    def _state_fresh_s(self) -> float:
        """How old a robot state may be to command from: state_timeout_s, or 5 periods of the
        expected rate if longer (a slower robot must not trip it between two states)."""
        return max(self.limits.state_timeout_s, 5.0 / self.settings.state_rate_hint)

    def on_estop(self, message: EStop) -> None:
        """A published e-stop: it only ever engages (resets are queries, set_estop)."""
        self.engage(message.reason, message.source)

    def engage(self, reason: str, source: str) -> None:
        with self.lock:
            if self.mode == "estop":
                return
            self._latch(reason, source)
        self.actions.request("stop")

    def reset(self) -> Ack | ErrorReply:
        with self.lock:
            robot = self.robot
            if robot is not None and robot.estop_button == AssemblyState.ESTOP_BUTTON_PRESSED:
                return ErrorReply(
                    error="refused",
                    detail="Baxter's e-stop button is pressed: release it (twist) first",
                    side="robot",
                )
            if self.mode == "estop":
                log.warning("e-stop reset: resetting and enabling Baxter; safe until commanded")
            self.mode = "safe"
            self.estop_reason = self.estop_source = ""
        self.actions.request("reset_enable")
        return Ack(side="robot")

    def _latch(self, reason: str, source: str) -> None:
        self.mode = "estop"
        self.estop_reason, self.estop_source = reason[:200], source[:64]
        log.warning("E-STOP latched (%s): %s", source, reason)

    def _enter_safe(self, why: str) -> None:
        self.mode = "safe"
        log.warning("safe mode: %s; Baxter holds its angles", why)

    def get_limits(self) -> LimitsReport:
        with self.lock:
            return LimitsReport(side="robot", limits=self.limits)

    def set_limits(self, limits: SafetyLimits) -> Ack:
        with self.lock:
            self.limits = limits
            if self.link is not None:  # else attach() sends it once ROS is up
                self.link.set_command_timeout(limits.command_timeout_s)
            applied = self.stamps.last_seq + 1
        log.info("limits revision %d in force", limits.revision)
        return Ack(side="robot", revision=limits.revision, applied_at_state_seq=applied)

    def get_estop(self) -> EStopReport:
        with self.lock:
            return EStopReport(
                side="robot",
                engaged=self.mode == "estop",
                reason=self.estop_reason,
                source=self.estop_source,
            )

    def set_estop(self, message: EStop) -> Ack | ErrorReply:
        if message.engaged:
            self.engage(message.reason, message.source)
            return Ack(side="robot")
        return self.reset()

    # --- main loop -----------------------------------------------------------------------

    def watchdog(self, now: int) -> bool:
        """Trip into safe mode on command silence or stale robot state; True while commanding."""
        with self.lock:
            if self.mode != "torque":
                return False
            if now - self.last_command_ns > self.limits.command_timeout_s * 1e9:
                self.watchdog_trips += 1
                self._enter_safe(
                    f"no command for {self.limits.command_timeout_s * 1e3:.0f} ms, stopped forwarding"
                )
                return False
            if now - self.sample_ns > self._state_fresh_s() * 1e9:
                self._enter_safe("no /robot/joint_states, stopped forwarding")
                return False
            return True

    def leave_torque_mode(self) -> None:
        """Like baxter_interface's exit_control_mode: timeout back to 0.2 s, hold the angles."""
        with self.lock:
            self.closing = True
            self.mode = "safe" if self.mode == "torque" else self.mode
            self.link.set_command_timeout(EXIT_COMMAND_TIMEOUT_S)
            if self.sample is not None:
                self.link.hold(self.names, self.sample.position)

    def status(self, seq: int, ros_connected: bool) -> RobotStatus:
        with self.lock:
            commanding = self.mode == "torque"
            return RobotStatus(
                seq=seq,
                stamp_ns=time.time_ns(),
                backend="gateway",
                clock="robot",
                mode=self.mode,
                gravity_compensation=not (
                    commanding and self.settings.suppress_gravity_compensation
                ),
                steps=self.steps,
                lateness=self.state_delay.summary(),
                missed_commands=self.missed_commands,
                watchdog_trips=self.watchdog_trips,
                answered_pct=self.answered.update(self.steps, self.missed_commands),
                command_latency=self.answers.window.summary(),
                command_latency_histogram=self.answers.histogram.tolist(),
                limit_ticks=dict(self.limit_ticks),
                commands_forwarded=self.forwarded,
                rejected=self.rejects.snapshot(),
                limits_revision=self.limits.revision,
                estop_engaged=self.mode == "estop",
                robot_enabled=None if self.robot is None else bool(self.robot.enabled),
                ros_connected=ros_connected,
            )


def _status_loop(gateway: Gateway, session: zenoh.Session, stop: threading.Event) -> None:
    from .ros_link import master_reachable

    publisher = Publisher(
        session, keys.status(gateway.settings.robot, "robot"), RobotStatus, STATUS
    )
    last_steps, last_t = 0, time.monotonic()
    warned_rate = False
    while not stop.wait(1.0):
        connected = master_reachable(gateway.settings.ros_master_uri)
        publisher.put(gateway.status(publisher.next_seq(), connected))
        now, steps = time.monotonic(), gateway.steps
        rate = (steps - last_steps) / (now - last_t)
        last_steps, last_t = steps, now
        hint = gateway.settings.state_rate_hint
        if steps and not warned_rate and abs(rate - hint) > 0.25 * hint:
            log.warning(
                "/robot/joint_states arrives at %.0f Hz, not the %.0f Hz of --state-rate-hint",
                rate,
                hint,
            )
            warned_rate = True


def main(settings: GatewaySettings, stop: threading.Event) -> int:
    from .ros_link import BaxterLink, wait_for_master

    with bus.open_session(settings, stop=stop) as session:
        gateway = Gateway(settings, session, stop)
        robot = settings.robot
        # Started under an engaged e-stop: latched, and Baxter is stopped once ROS is up.
        if (latched := latched_at_startup(session, robot)) is not None:
            gateway.engage(latched.reason, latched.source)
        stop_serving = [
            bus.serve(session, keys.limits(robot), SafetyLimits, gateway.get_limits,
                      gateway.set_limits, gateway.rejects, side="robot"),
            *serve_estop(session, robot, gateway.get_estop, gateway.set_estop, gateway.rejects,
                         "robot"),
        ]  # fmt: skip
        subscribers = [subscribe_engage(session, robot, gateway.on_estop, gateway.rejects)]
        status = threading.Thread(
            target=_status_loop, args=(gateway, session, stop), name="status", daemon=True
        )
        status.start()
        if not wait_for_master(settings.ros_master_uri, stop):
            return _close(stop_serving, subscribers, status)
        link = BaxterLink(
            settings.side,
            settings.ros_master_uri,
            settings.node_name,
            gateway.on_ros_joint_state,
            gateway.on_ros_robot_state,
        )
        gateway.attach(link)
        subscribers.append(
            bus.subscribe(
                session,
                keys.joint_command(robot),
                JointCommand,
                gateway.on_command,
                gateway.rejects,
            )
        )
        log.info(
            "gateway ready: %s arm of the Baxter at %s <-> Zenoh %s",
            settings.side,
            settings.ros_master_uri,
            keys.joint_state(robot).rsplit("/", 1)[0],
        )
        try:
            _run(gateway, session, link, stop)
        finally:
            gateway.leave_torque_mode()
            time.sleep(EXIT_FLUSH_S)
            link.shutdown()
            gateway.actions.wake()
        return _close(stop_serving, subscribers, status)


def _run(gateway: Gateway, session: zenoh.Session, link: Any, stop: threading.Event) -> None:
    settings = gateway.settings
    token = None
    enable_checked = False
    next_gravity = next_cuff = 0
    while not stop.wait(WATCHDOG_PERIOD_S):
        now = time.monotonic_ns()
        commanding = gateway.watchdog(now)
        if commanding and settings.suppress_gravity_compensation and now >= next_gravity:
            link.suppress_gravity_compensation()
            next_gravity = now + int(GRAVITY_SUPPRESS_PERIOD_S * 1e9)
        if commanding and now >= next_cuff:
            link.suppress_cuff_interaction()
            next_cuff = now + int(CUFF_SUPPRESS_PERIOD_S * 1e9)
        if token is None and gateway.sample is not None:
            token = bus.declare_token(session, keys.health(settings.robot, "robot"))
            log.info("robot joint states arriving: health/robot declared")
        if not enable_checked and gateway.robot is not None:
            enable_checked = True
            state = gateway.robot  # a stopped robot was latched by on_ros_robot_state
            # Latched at start: enabling would supersede the stop RobotActions is sending.
            if not state.stopped and not state.enabled and gateway.mode != "estop":
                log.info("Baxter is disabled: enabling it")
                gateway.actions.request("enable")
    if token is not None:
        token.undeclare()


def _close(
    stop_serving: list[Callable[[], None]], subscribers: list[Any], status: threading.Thread
) -> int:
    for stop_one in stop_serving:
        stop_one()
    for subscriber in subscribers:
        subscriber.undeclare()
    status.join(timeout=2.0)
    return 0
