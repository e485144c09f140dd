"""The simulator's backend of the robot-side shell: ``ArmSim`` stepped by one of two clocks.

The shell (services/robot_side) serves limits and e-stop, takes commands and e-stops and
publishes the status; this module is what only the simulator knows. Threads: the loop (owns
the physics, publishes state and scenario), Zenoh's callback threads (commands handed to the
``CommandInbox``, e-stop, limits and perturbations straight to the sim under ``lock``) and the
shell's query and status threads. The loop holds ``lock`` while it steps and publishes, so a
handler's change lands between two steps, never inside one. With ``--robots`` one
``ArmsLoop`` steps several arms' SimBackends (one robot id each) over one world, one lock.
"""

from __future__ import annotations

import gc
import logging
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any, Final

import numpy as np

from bioimp.runtime import bus
from bioimp.runtime.realtime import DeadlineTimer, acquire_realtime, prioritise_io
from bioimp.runtime.timing import Window
from schemas import keys
from schemas.codec import encode
from schemas.description import RobotDescription
from schemas.messages import (
    JointCommand,
    JointState,
    Perturbation,
    SafetyLimits,
    ScenarioState,
    Vec3,
)
from schemas.status import RobotBackend
from services.robot_side import RobotShell
from services.robot_sim.core import Arms, ArmSim
from services.robot_sim.nonideal import parse_effects
from services.robot_sim.settings import SimSettings

log = logging.getLogger("bioimp.sim")
SCENARIO_PERIOD_S = 0.01
"""ScenarioState every 10 ms of simulated time (every 10th step at 1 kHz), plenty for a 0.5 Hz
partner."""


class CommandInbox:
    """Hands JointCommands from Zenoh's thread to the loop; refuses those that answer no state.

    lockstep: only the command answering the latest published state is taken. realtime: the
    freshest command answering one of the last ``window`` states, each state's at most once.
    """

    def __init__(self, lockstep: bool, window: int) -> None:
        self._cond = threading.Condition()
        self._lockstep = lockstep
        self.window = window
        self.published = -1
        self._taken = -1
        self._command: JointCommand | None = None
        self._woken = False

    def set_published(self, seq: int) -> None:
        with self._cond:
            self.published = seq
            if self._command is not None and self._lockstep and self._command.state_seq != seq:
                self._command = None

    def put(self, command: JointCommand) -> str | None:
        """None if accepted (it answers one of the states the loop may still apply), else why
        not."""
        with self._cond:
            seq = command.state_seq
            if seq > self.published:
                reason = "unknown_state_seq"
            elif seq == self._taken:
                reason = "duplicate"
            elif seq < self._taken or (
                seq < self.published if self._lockstep else seq <= self.published - self.window
            ):
                reason = "stale"
            else:
                if self._command is None or seq >= self._command.state_seq:
                    self._command = command
                self._cond.notify_all()
                return None
        return reason

    def take(self, timeout: float) -> JointCommand | None:
        """The accepted command, waiting up to ``timeout`` s; None on timeout or ``wake``."""
        with self._cond:
            if self._command is None and timeout > 0:
                self._cond.wait_for(lambda: self._command is not None or self._woken, timeout)
            self._woken = False
            command, self._command = self._command, None
            if command is not None:
                self._taken = command.state_seq
            return command

    def wake(self) -> None:
        with self._cond:
            self._woken = True
            self._cond.notify_all()


class SimBackend:
    """The simulator behind the robot-side shell: ``ArmSim`` stepped by one of two clocks."""

    backend: Final[RobotBackend] = "sim"

    def __init__(
        self,
        settings: SimSettings,
        node: bus.Node,
        sim: ArmSim,
        stop: threading.Event,
        robot: str | None = None,
        lock: threading.Lock | None = None,
    ) -> None:
        """``robot`` (default settings.robot) and ``lock`` (default its own) for one arm of
        several: ``ArmsLoop`` steps them all under the one lock."""
        self.settings = settings
        self.sim = sim
        self.stop = stop
        self.robot = robot = robot or settings.robot
        self.lock = lock or threading.Lock()
        self.inbox = CommandInbox(settings.clock == "lockstep", sim.timeout_ticks)
        self.lateness = Window()
        self.deadline_misses = 0
        self.limits_revision = sim.limits.revision
        self.joint_names = list(sim.model.joints)
        self._description = sim.model.description(sim.gravity_compensation)
        self._scenario_every = max(1, round(SCENARIO_PERIOD_S / sim.period_s))
        self._rate_from = (time.monotonic(), sim.sim_time)
        self.state_pub = node.publisher(keys.joint_state(robot), JointState, bus.CONTROL)
        self.telemetry_pub = node.publisher(
            keys.telemetry(robot, "joint_state"), JointState, bus.TELEMETRY
        )
        self.telemetry_every = keys.telemetry_every(1000.0)
        self.scenario_pub = node.publisher(keys.scenario(robot), ScenarioState, bus.TELEMETRY)
        self.shell = RobotShell(node, robot, self)
        self.answers = self.shell.answers

    def start(self, node: bus.Node) -> None:
        self.shell.start()
        node.subscriber(
            keys.perturb(self.robot),
            Perturbation,
            lambda m, _s: self._perturb(m),
            self.shell.rejects,
        )
        self.shell.ready()

    # --- the backend (Zenoh threads) ----------------------------------------------------

    def apply(self, command: JointCommand) -> str | None:
        return self.inbox.put(command)

    def engage(self, reason: str, source: str) -> None:
        with self.lock:
            self.sim.engage_estop(reason, source)
        log.warning("e-stop engaged by %s: %s", source, reason)
        self.inbox.wake()

    def reset(self, source: str) -> None:
        with self.lock:
            self.sim.reset_estop()
        log.info("e-stop reset by %s: holding until fresh commands", source)

    def estop(self) -> tuple[bool, str, str]:
        sim = self.sim
        return sim.estop_engaged, sim.estop_reason, sim.estop_source

    def limits_in_force(self) -> SafetyLimits:
        return self.sim.limits

    def description(self) -> RobotDescription:
        return self._description

    def set_limits(self, limits: SafetyLimits) -> int:
        with self.lock:
            self.sim.set_limits(limits)
            self.inbox.window = self.sim.timeout_ticks
            self.limits_revision = limits.revision
            return max(self.inbox.published, 0)

    def status(self, final: bool) -> dict[str, Any]:
        sim = self.sim
        now, now_sim = time.monotonic(), sim.sim_time
        wall, sim_time = self._rate_from
        self._rate_from = (now, now_sim)
        return {
            "clock": self.settings.clock,
            "mode": sim.mode,
            "scenario": sim.scenario.name,
            "gravity_compensation": sim.gravity_compensation,
            "steps": sim.steps,
            "sim_time": now_sim,
            "real_time_factor": None if final else (now_sim - sim_time) / (now - wall),
            "lateness": self.lateness.summary(),
            "deadline_misses": self.deadline_misses,
            "missed_commands": sim.missed_commands,
            "watchdog_trips": sim.watchdog_trips,
            "limit_ticks": dict(sim.limit_ticks),
            "limits_revision": self.limits_revision,
        }

    def _perturb(self, message: Perturbation) -> None:
        f, t = message.force, message.torque
        with self.lock:
            ok = self.sim.perturb(
                message.link, (f.x, f.y, f.z), (t.x, t.y, t.z), message.duration_s
            )
        if not ok:
            self.shell.rejects.reject("unknown_link", f"perturbation on {message.link!r}")

    # --- outputs ------------------------------------------------------------------------

    def _publish_state(self) -> None:
        sim = self.sim
        q, qd, effort = sim.measured
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd)) and np.all(np.isfinite(effort))):
            raise FloatingPointError(f"the simulation diverged at step {sim.steps}")
        # Announce the seq before publishing: the answer may arrive before put() returns.
        self.inbox.set_published(sim.steps)
        stamp_ns = time.time_ns()
        self.answers.published(sim.steps, stamp_ns)
        payload = encode(
            JointState.model_construct(
                seq=sim.steps,
                stamp_ns=stamp_ns,
                name=self.joint_names,
                position=q.tolist(),
                velocity=qd.tolist(),
                effort=effort.tolist(),
                sim_time=sim.sim_time,
            )
        )
        self.state_pub.put_raw(payload)
        if sim.steps % self.telemetry_every == 0:  # the same bytes: no second encoding
            self.telemetry_pub.put_raw(payload)
        if sim.steps % self._scenario_every == 0:
            self._publish_scenario()

    def _publish_scenario(self) -> None:
        sim, p = self.sim, self.sim.partner
        self.scenario_pub.put(
            ScenarioState(
                seq=self.scenario_pub.next_seq(),
                stamp_ns=time.time_ns(),
                scenario=sim.scenario.name,  # type: ignore[arg-type]
                phase=p.phase,
                sim_time=sim.sim_time,
                force=Vec3(x=p.force[0], y=p.force[1], z=p.force[2]),
                point=Vec3(x=p.point[0], y=p.point[1], z=p.point[2]),
                link=p.link,
                saw_position=p.saw_position,
                cycle=p.cycle,
                perturbation_active=sim.perturbation_active,
            )
        )

    # --- the loop -----------------------------------------------------------------------

    def _wake_on_stop(self) -> None:
        self.stop.wait()
        self.inbox.wake()

    def _step(self, command: JointCommand | None) -> None:
        with self.lock:
            self.sim.step(None if command is None else command.effort)
            self._publish_state()

    def _done(self) -> bool:
        duration = self.settings.duration_s
        return self.stop.is_set() or (duration is not None and self.sim.sim_time >= duration - 1e-9)

    def run_lockstep(self) -> None:
        timeout = self.settings.lockstep_timeout_s
        # Nothing steps before the first command: state 0 is re-sent (same seq, fresh stamp)
        # until a controller answers it, so a run does not depend on who started first.
        with self.lock:
            self._publish_state()
        while not self.stop.is_set():
            command = self.inbox.take(timeout)
            if command is not None:
                break
            with self.lock:
                self._publish_state()
        else:
            return
        self._step(command)
        while not self._done():
            # While the e-stop is latched commands are ignored: step at about real time.
            command = self.inbox.take(self.sim.period_s if self.sim.estop_engaged else timeout)
            if self.stop.is_set():
                break
            self._step(command)

    def run_realtime(self) -> None:
        timer = DeadlineTimer(self.sim.period_s)
        with self.lock:
            self._publish_state()
        while not self._done():
            self.lateness.add(timer.wait())
            self.deadline_misses = timer.missed
            self._step(self.inbox.take(0.0))

    def run(self) -> None:
        # Threads started here inherit the loop's scheduler: a status thread at normal
        # priority, preempted while it holds the GIL, stalled the realtime loop (commands
        # went stale by seconds on a loaded machine).
        self.shell.publish_status()
        threading.Thread(target=self._wake_on_stop, name="sim-stop", daemon=True).start()
        log.info(
            "sim ready: robot %s, model %s, scenario %s, %s clock at %g Hz (%d physics steps of %g ms), "
            "gravity compensation %s, seed %d",
            self.robot,
            self.sim.model.name,
            self.sim.scenario.name,
            self.settings.clock,
            self.settings.rate_hz,
            self.sim.substeps,
            self.sim.dt * 1e3,
            "on" if self.sim.gravity_compensation else "off",
            self.settings.seed,
        )
        run_clock(self)


class ArmsLoop:
    """One loop for several arms of one ``Arms`` world, each behind its own ``SimBackend``
    (shell, robot id, inbox, publishers) sharing one lock: every period each arm takes its own
    command (or none: its own watchdog), the world steps once, every arm publishes its state.
    The clocks are SimBackend's; in lockstep the world waits for each arm's command (an arm
    in e-stop is not waited for)."""

    def __init__(
        self, settings: SimSettings, arms: Arms, sides: Sequence[SimBackend], stop: threading.Event
    ) -> None:
        self.settings = settings
        self.arms = arms
        self.sides = tuple(sides)
        self.stop = stop
        self.lock = sides[0].lock
        self._efforts: list[list[float] | None] = [None] * len(sides)
        """Each arm's command of this period, reused every period."""

    def _take(self, i: int, timeout: float) -> None:
        command = self.sides[i].inbox.take(timeout)
        self._efforts[i] = None if command is None else command.effort

    def _step(self) -> None:
        with self.lock:
            self.arms.step(self._efforts)
            for side in self.sides:
                side._publish_state()

    def _done(self) -> bool:
        return self.sides[0]._done()

    def run_lockstep(self) -> None:
        timeout, sides, efforts = self.settings.lockstep_timeout_s, self.sides, self._efforts
        with self.lock:
            for side in sides:
                side._publish_state()
        # Nothing steps before every arm's first command; until then a waiting arm's state 0
        # is re-sent, as one arm's is.
        while not self.stop.is_set() and None in efforts:
            for i, side in enumerate(sides):
                if efforts[i] is None:
                    self._take(i, timeout)
                    if efforts[i] is None:
                        with self.lock:
                            side._publish_state()
        while not self.stop.is_set():
            self._step()
            if self._done():
                break
            for i, side in enumerate(sides):
                self._take(i, side.sim.period_s if side.sim.estop_engaged else timeout)

    def run_realtime(self) -> None:
        timer = DeadlineTimer(self.arms.period_s)
        with self.lock:
            for side in self.sides:
                side._publish_state()
        while not self._done():
            late = timer.wait()
            for i, side in enumerate(self.sides):
                side.lateness.add(late)
                side.deadline_misses = timer.missed
                self._take(i, 0.0)
            self._step()

    def run(self) -> None:
        for side in self.sides:  # threads started from the loop's thread: SimBackend.run
            side.shell.publish_status()
            log.info("sim ready: robot %s, model %s", side.robot, side.sim.model.name)
        threading.Thread(target=self._wake_on_stop, name="sim-stop", daemon=True).start()
        log.info(
            "one world, %d arms: scenario %s, %s clock at %g Hz, gravity compensation %s, seed %d",
            len(self.sides),
            self.settings.scenario,
            self.settings.clock,
            self.settings.rate_hz,
            "on" if self.settings.gravity_compensation else "off",
            self.settings.seed,
        )
        run_clock(self)

    def _wake_on_stop(self) -> None:
        self.stop.wait()
        for side in self.sides:
            side.inbox.wake()


def run_clock(loop: SimBackend | ArmsLoop) -> None:
    """The loop on its clock until done or stopped; everything else stops after it."""
    try:
        if loop.settings.clock == "lockstep":
            loop.run_lockstep()
        else:
            loop.run_realtime()
    finally:
        loop.stop.set()


def main(settings: SimSettings, stop: threading.Event) -> int:
    if settings.robots is not None:
        return main_arms(settings, stop)
    try:
        sim = ArmSim(
            settings.scenario,
            seed=settings.seed,
            gravity_compensation=settings.gravity_compensation,
            saw_frequency_hz=settings.saw_frequency_hz,
            gui=settings.gui,
            rate_hz=settings.rate_hz,
            effects=parse_effects(settings.effects),
            model=settings.model,
        )
    except (RuntimeError, ValueError, OSError) as exc:
        log.error("cannot start the simulation: %s", exc)
        return 2
    if sim.nonideal is not None:
        log.info("non-ideal arm: %s", sim.nonideal.describe())

    def loop(node: bus.Node) -> SimBackend:
        side = SimBackend(settings, node, sim, stop)
        side.start(node)
        return side

    return _serve(
        settings, stop, loop, sim.close,
        lambda: f"sim stopped at {sim.sim_time:.3f} s simulated after {sim.steps} steps",
    )  # fmt: skip


def main_arms(settings: SimSettings, stop: threading.Event) -> int:
    """``--robots``: several arms in one world, each its own robot id (ArmsLoop)."""
    robots = tuple((settings.robots or "").split(","))
    try:
        arms = Arms(
            robots,
            settings.scenario,
            seed=settings.seed,
            gravity_compensation=settings.gravity_compensation,
            gui=settings.gui,
            rate_hz=settings.rate_hz,
        )
    except (RuntimeError, ValueError, OSError) as exc:
        log.error("cannot start the simulation: %s", exc)
        return 2

    def loop(node: bus.Node) -> ArmsLoop:
        lock = threading.Lock()
        sides = [
            SimBackend(settings, node, sim, stop, robot, lock)
            for robot, sim in zip(robots, arms.sims, strict=True)
        ]
        for side in sides:
            side.start(node)
        return ArmsLoop(settings, arms, sides, stop)

    return _serve(
        settings, stop, loop, arms.close,
        lambda: f"sim stopped at {arms.sims[0].sim_time:.3f} s simulated",
    )  # fmt: skip


def _serve(
    settings: SimSettings,
    stop: threading.Event,
    loop: Callable[[bus.Node], SimBackend | ArmsLoop],
    close: Callable[[], None],
    stopped: Callable[[], str],
) -> int:
    """Open the node, build the loop on it, run it (realtime: scheduled first), close the
    world whatever happens; the exit code."""
    if settings.clock == "realtime":  # before the session: Zenoh's threads inherit it
        log.info("scheduler: %s", prioritise_io())
    try:
        with bus.Node.open(settings, stop=stop) as node:
            running = loop(node)
            if settings.clock == "realtime":
                log.info("scheduler: %s", acquire_realtime(lock_memory=False, freeze_gc=False))
                gc.freeze()
            try:
                running.run()
            except FloatingPointError as exc:
                log.error("%s", exc)
                return 1
        log.info("%s", stopped())
        return 0
    except ConnectionError as exc:
        log.error("%s", exc)
        return 1
    finally:
        close()
