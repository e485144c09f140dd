"""The robot side over Zenoh: wraps ``ArmSim`` with the contract's keys and both clocks.

Threads: the loop (owns the physics, publishes state and scenario), Zenoh's callback threads
(decode and hand over: commands to the ``CommandInbox``, e-stop and perturbations straight to
the sim under ``lock``), the queryable threads (limits, e-stop) and a 1 Hz status thread.
The loop holds ``lock`` while it steps and publishes, so a handler's change lands between
two steps, never inside one.
"""

from __future__ import annotations

import gc
import logging
import threading
import time

import numpy as np
import zenoh

from bioimp.runtime import bus
from bioimp.runtime.estop import latched_at_startup, serve_estop, subscribe_engage
from bioimp.runtime.realtime import DeadlineTimer, acquire_realtime, prioritise_io
from bioimp.runtime.timing import AnsweredShare, AnswerLatency, Window
from schemas import keys
from schemas.codec import Rejected, decode, encode
from schemas.messages import (
    Ack,
    EStop,
    EStopReport,
    JointCommand,
    JointState,
    LimitsReport,
    Perturbation,
    SafetyLimits,
    ScenarioState,
    Vec3,
)
from schemas.robot import joint_names
from schemas.status import RobotStatus
from services.robot_sim.core import ArmSim
from services.robot_sim.nonideal import parse_effects
from services.robot_sim.settings import SimSettings

log = logging.getLogger("bioimp.sim")
JOINT_NAMES = list(joint_names("left"))
SCENARIO_PERIOD_S = 0.01
"""ScenarioState every 10 ms of simulated time (every 10th step at 1 kHz), plenty for a 0.5 Hz
partner."""


def classify(rejected: Rejected) -> str:
    """A counter label for a refused JointCommand: which rule it broke."""
    if rejected.reason != "validation":
        return rejected.reason
    parts = rejected.detail.split("; ")
    if any("finite number" in p for p in parts):
        return "non_finite"
    if any(p.startswith("mode:") for p in parts):
        return "wrong_mode"
    if any(p.startswith("effort:") and ("at least" in p or "at most" in p) for p in parts):
        return "wrong_length"
    return "validation"


class CommandInbox:
    """Hands JointCommands from Zenoh's thread to the loop; refuses those that answer no state.

    lockstep: only the command answering the latest published state is taken. realtime: the
    freshest command answering one of the last ``window`` states, each state's at most once.
    """

    def __init__(self, rejects: bus.RejectCounter, lockstep: bool, window: int) -> None:
        self._cond = threading.Condition()
        self._rejects = rejects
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

    def put(self, command: JointCommand) -> bool:
        """True if accepted (it answers one of the states the loop may still apply)."""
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
                return True
        self._rejects.reject(reason, f"command for state {seq}, latest state {self.published}")
        return False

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


class RobotSide:
    def __init__(
        self, settings: SimSettings, session: zenoh.Session, sim: ArmSim, stop: threading.Event
    ) -> None:
        self.settings = settings
        self.session = session
        self.sim = sim
        self.stop = stop
        self.lock = threading.Lock()
        self.rejects = bus.RejectCounter("sim")
        self.inbox = CommandInbox(self.rejects, settings.clock == "lockstep", sim.timeout_ticks)
        self.lateness = Window()
        self.answers = AnswerLatency()
        self.answered = AnsweredShare()
        self.deadline_misses = 0
        self.limits_revision = sim.limits.revision
        self._scenario_every = max(1, round(SCENARIO_PERIOD_S / sim.period_s))
        robot = settings.robot
        self.state_pub = bus.Publisher(session, keys.joint_state(robot), JointState, bus.CONTROL)
        self.telemetry_pub = bus.Publisher(
            session, keys.telemetry(robot, "joint_state"), JointState, bus.TELEMETRY
        )
        self.telemetry_every = keys.telemetry_every(1000.0)
        self.scenario_pub = bus.Publisher(
            session, keys.scenario(robot), ScenarioState, bus.TELEMETRY
        )
        self.status_pub = bus.Publisher(
            session, keys.status(robot, "robot"), RobotStatus, bus.STATUS
        )
        # Started under an engaged e-stop (a restart, or engaged before this id ever ran):
        # hold from the first step; asked before subscribing, as the controller does.
        if (latched := latched_at_startup(session, robot)) is not None:
            sim.engage_estop(latched.reason, latched.source)
        self._undeclare = [
            session.declare_subscriber(keys.joint_command(robot), self._on_command).undeclare,
            subscribe_engage(session, robot, self._on_estop, self.rejects).undeclare,
            bus.subscribe(
                session,
                keys.perturb(robot),
                Perturbation,
                lambda m, _s: self._perturb(m),
                self.rejects,
            ).undeclare,
            bus.serve(
                session,
                keys.limits(robot),
                SafetyLimits,
                self._get_limits,
                self._set_limits,
                self.rejects,
                "robot",
            ),
            *serve_estop(session, robot, self._get_estop, self._set_estop, self.rejects, "robot"),
        ]
        self.token = bus.declare_token(session, keys.health(robot, "robot"))

    # --- inputs (Zenoh threads) ---------------------------------------------------------

    def _on_command(self, sample: zenoh.Sample) -> None:
        arrived_ns = time.time_ns()
        result = decode(JointCommand, sample.payload.to_bytes(), str(sample.encoding))
        if isinstance(result, Rejected):
            self.rejects.reject(classify(result), f"{sample.key_expr}: {result.detail}")
            return
        if self.inbox.put(result):
            self.answers.answered(result.state_seq, arrived_ns)

    def _on_estop(self, message: EStop) -> None:
        self._estop(message)

    def _estop(self, message: EStop) -> Ack:
        with self.lock:
            if message.engaged:
                self.sim.engage_estop(message.reason, message.source)
            else:
                self.sim.reset_estop()
        if message.engaged:
            log.warning("e-stop engaged by %s: %s", message.source, message.reason)
            self.inbox.wake()
        else:
            log.info("e-stop reset by %s: holding until fresh commands", message.source)
        return Ack(side="robot")

    def _perturb(self, message: Perturbation) -> None:
        f, t = message.force, message.torque
        with self.lock:
            ok = self.sim.perturb(
                message.link, (f.x, f.y, f.z), (t.x, t.y, t.z), message.duration_s
            )
        if not ok:
            self.rejects.reject("unknown_link", f"perturbation on {message.link!r}")

    def _get_limits(self) -> LimitsReport:
        return LimitsReport(side="robot", limits=self.sim.limits)

    def _set_limits(self, limits: SafetyLimits) -> Ack:
        with self.lock:
            self.sim.set_limits(limits)
            self.inbox.window = self.sim.timeout_ticks
            self.limits_revision = limits.revision
            applied = max(self.inbox.published, 0)
        log.info("limits revision %d in force from state %d", limits.revision, applied)
        return Ack(side="robot", revision=limits.revision, applied_at_state_seq=applied)

    def _get_estop(self) -> EStopReport:
        sim = self.sim
        return EStopReport(
            side="robot",
            engaged=sim.estop_engaged,
            reason=sim.estop_reason,
            source=sim.estop_source,
        )

    def _set_estop(self, message: EStop) -> Ack:
        return self._estop(message)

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
                name=JOINT_NAMES,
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

    def status(self, real_time_factor: float | None) -> RobotStatus:
        sim = self.sim
        return RobotStatus(
            seq=self.status_pub.next_seq(),
            stamp_ns=time.time_ns(),
            backend="sim",
            clock=self.settings.clock,
            mode=sim.mode,
            scenario=sim.scenario.name,
            gravity_compensation=sim.gravity_compensation,
            steps=sim.steps,
            sim_time=sim.sim_time,
            real_time_factor=real_time_factor,
            lateness=self.lateness.summary(),
            deadline_misses=self.deadline_misses,
            missed_commands=sim.missed_commands,
            watchdog_trips=sim.watchdog_trips,
            answered_pct=self.answered.update(sim.steps, sim.missed_commands),
            command_latency=self.answers.window.summary(),
            command_latency_histogram=self.answers.histogram.tolist(),
            limit_ticks=dict(sim.limit_ticks),
            rejected=self.rejects.snapshot(),
            limits_revision=self.limits_revision,
            estop_engaged=sim.estop_engaged,
        )

    def _status_loop(self) -> None:
        wall, sim_time = time.monotonic(), self.sim.sim_time
        while not self.stop.wait(1.0):
            now, now_sim = time.monotonic(), self.sim.sim_time
            try:
                self.status_pub.put(self.status((now_sim - sim_time) / (now - wall)))
            except Exception:
                log.exception("status publish failed")
            wall, sim_time = now, now_sim

    # --- the loop -----------------------------------------------------------------------

    def _wake_on_stop(self) -> None:
        self.stop.wait()
        self.inbox.wake()

    def _step(self, command: JointCommand | None) -> None:
        with self.lock:
            self.sim.step(None if command is None else command.effort)
            self._publish_state()

    def _done(self) -> bool:
        duration = self.settings.duration
        return self.stop.is_set() or (duration is not None and self.sim.sim_time >= duration - 1e-9)

    def run_lockstep(self) -> None:
        timeout = self.settings.lockstep_timeout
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
        status = threading.Thread(target=self._status_loop, name="sim-status", daemon=True)
        status.start()
        threading.Thread(target=self._wake_on_stop, name="sim-stop", daemon=True).start()
        log.info(
            "sim ready: robot %s, scenario %s, %s clock at %g Hz (%d physics steps of %g ms), "
            "gravity compensation %s, seed %d",
            self.settings.robot,
            self.sim.scenario.name,
            self.settings.clock,
            self.settings.rate,
            self.sim.substeps,
            self.sim.dt * 1e3,
            "on" if self.sim.gravity_compensation else "off",
            self.settings.seed,
        )
        try:
            if self.settings.clock == "lockstep":
                self.run_lockstep()
            else:
                self.run_realtime()
        finally:
            self.stop.set()
            status.join(timeout=2.0)
            self.status_pub.put(self.status(None))

    def close(self) -> None:
        for undeclare in self._undeclare:
            try:
                undeclare()
            except Exception:
                log.debug("undeclare failed", exc_info=True)
        self.token.undeclare()
        for pub in (self.state_pub, self.telemetry_pub, self.scenario_pub, self.status_pub):
            pub.undeclare()


def main(settings: SimSettings, stop: threading.Event) -> int:
    try:
        sim = ArmSim(
            settings.scenario,
            seed=settings.seed,
            gravity_compensation=settings.gravity_compensation,
            saw_frequency_hz=settings.saw_frequency,
            gui=settings.gui,
            rate_hz=settings.rate,
            effects=parse_effects(settings.effects),
        )
    except (RuntimeError, ValueError) as exc:
        log.error("cannot start the simulation: %s", exc)
        return 2
    if sim.nonideal is not None:
        log.info("non-ideal arm: %s", sim.nonideal.describe())
    if settings.clock == "realtime":  # before the session: Zenoh's threads inherit it
        log.info("scheduler: %s", prioritise_io())
    try:
        with bus.open_session(settings, stop=stop) as session:
            side = RobotSide(settings, session, sim, stop)
            try:
                if settings.clock == "realtime":
                    log.info("scheduler: %s", acquire_realtime(lock_memory=False, freeze_gc=False))
                    gc.freeze()
                side.run()
            except FloatingPointError as exc:
                log.error("%s", exc)
                return 1
            finally:
                side.close()
        log.info("sim stopped at %.3f s simulated after %d steps", sim.sim_time, sim.steps)
        return 0
    except ConnectionError as exc:
        log.error("%s", exc)
        return 1
    finally:
        sim.close()
