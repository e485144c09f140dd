"""The controller process: Zenoh in and out around the Runner, one loop thread, 1 Hz status.

Threads:

- Zenoh's receive thread decodes each JointState (or a Rejected) and drops it in a one-slot
  mailbox (``bus.Latest``): the newest wins, so no queue builds behind a slow tick. A bad
  one it replaces before the loop took it is still counted, by reason (``count_unseen``).
- The loop thread takes from the mailbox and runs ``Runner.update``; with the state clock at
  once per state, with the internal clock on a drift-free deadline timer using the freshest
  state. It is the only thread that touches the law.
- Query handlers (gains, limits, e-stop) run on the helper's serve threads; a set hands its
  change to the loop and waits, bounded, until the loop applied it and handled a state.
- The main thread publishes status once per second; a describe thread asks the robot's
  description once before states are taken and every DESCRIPTION_POLL_S after, handing each
  answer to the loop (``Runner.submit_description``).
"""

from __future__ import annotations

import logging
import threading
import time

import zenoh

from bioimp.runtime import bus
from bioimp.runtime.bus import CONTROL, STATUS, TELEMETRY, Latest, Publisher
from bioimp.runtime.estop import latched_at_startup, serve_estop, subscribe_engage
from bioimp.runtime.realtime import DeadlineTimer, acquire_realtime, prioritise_io
from bioimp.runtime.rejects import RejectCounter
from bioimp.runtime.timing import Window
from schemas import keys
from schemas.codec import Rejected, decode, encode
from schemas.description import RobotDescription
from schemas.messages import (
    Ack,
    AdaptationState,
    ErrorReply,
    EStop,
    EStopReport,
    Gains,
    JointCommand,
    JointState,
    LimitsReport,
    SafetyLimits,
)
from schemas.presets import preset
from schemas.stability import damping_refusal
from schemas.status import LATE_TICK_US, ControllerStatus

from .runner import Change, Runner, Tick
from .settings import ControllerSettings

log = logging.getLogger("bioimp.controller")

IDLE_WAKE_S = 0.01
"""State clock: how often the loop wakes without a state (to apply changes and age out)."""
DESCRIPTION_POLL_S = 1.0
"""How often the robot's description is asked again: a changed one faults within ~1 s."""
DESCRIPTION_TIMEOUT_S = 1.0


def fetch_description(session: zenoh.Session, robot: str) -> RobotDescription | str | None:
    """What ``bioimp/{robot}/description`` answers: the description, why it cannot be used
    (a string), or None when no robot side answers the key."""
    replies = bus.query(session, keys.description(robot), RobotDescription, None,
                        DESCRIPTION_TIMEOUT_S)  # fmt: skip
    if not replies:
        return None
    found = {r.value.urdf_sha256: r.value for r in replies if r.value is not None}
    errors = [r.error.detail for r in replies if r.error is not None]
    if errors:
        return errors[0]
    if len(found) > 1:
        return f"{len(found)} robot sides answer with different descriptions"
    return next(iter(found.values()))


def describe_loop(
    session: zenoh.Session, robot: str, runner: Runner, stop: threading.Event
) -> None:
    while not stop.wait(DESCRIPTION_POLL_S):
        try:
            runner.submit_description(fetch_description(session, robot))
        except Exception:  # a closing session: the next round or the exit
            log.exception("asking the robot's description failed")


class ControlLoop:
    """The loop thread: takes states, ticks the runner, publishes command and telemetry."""

    def __init__(
        self,
        settings: ControllerSettings,
        runner: Runner,
        mailbox: Latest[JointState | Rejected],
        commands: Publisher[JointCommand],
        adaptation: Publisher[AdaptationState],
        telemetry: Publisher[AdaptationState],
        stop: threading.Event,
        io_scheduler: str = "",
    ) -> None:
        self._settings = settings
        self._runner = runner
        self._mailbox = mailbox
        self._commands = commands
        self._adaptation = adaptation
        self._telemetry = telemetry
        self._telemetry_every = keys.telemetry_every(settings.rate_hz)
        self._stop = stop
        self.period_ns = int(1e9 / settings.rate_hz)
        self.compute = Window()
        """Runner.update per tick: judging the state, law.step and saturation."""
        self.latency = Window()
        """State stamp_ns (robot side) to command published (here), across processes."""
        self.jitter = Window()
        """Internal clock: how late each tick started after its absolute deadline."""
        self.ticks = 0
        self.commands_sent = 0
        self.overruns = 0
        self.late_ticks = 0
        self.timer: DeadlineTimer | None = None
        self.scheduler = "starting"
        self.io_scheduler = io_scheduler
        """What the Zenoh threads got (``prioritise_io``, before the session opened)."""
        self.started = threading.Event()
        """Set once the real-time setup is done (mlockall of a few hundred MB takes a while)."""
        self.thread = threading.Thread(target=self._run, name="control-loop", daemon=True)

    @property
    def deadline_misses(self) -> int:
        skipped = self.timer.missed if self.timer is not None else 0
        return self.overruns + skipped

    def _run(self) -> None:
        # Called on this thread: SCHED_FIFO applies to the calling thread only.
        if self._settings.realtime:
            self.scheduler = f"{acquire_realtime()}; {self.io_scheduler}"
        else:
            self.scheduler = "SCHED_OTHER (realtime not requested)"
        log.info("control loop: %s clock, %s", self._settings.clock, self.scheduler)
        self.started.set()
        try:
            if self._settings.clock == "state":
                self._run_state_clock()
            else:
                self._run_internal_clock()
        except Exception:
            log.exception("control loop failed; commanding nothing from now on")
            self._stop.set()

    def _run_state_clock(self) -> None:
        take, update, stop = self._mailbox.take, self._runner.update, self._stop
        perf, now = time.perf_counter_ns, time.time_ns
        period_ns = self.period_ns
        while not stop.is_set():
            item = take(IDLE_WAKE_S)
            started = perf()
            tick = update(item, now())
            if item is None:
                continue
            self.ticks += 1
            self.compute.add(perf() - started)
            if tick.torque is not None:
                self._publish(tick, tick.torque)
            if perf() - started > period_ns:
                self.overruns += 1

    def _run_internal_clock(self) -> None:
        take, update, stop = self._mailbox.take, self._runner.update, self._stop
        perf, now = time.perf_counter_ns, time.time_ns
        timer = self.timer = DeadlineTimer(self.period_ns / 1e9)
        late_ns = LATE_TICK_US * 1000
        while not stop.is_set():
            lateness = timer.wait()
            self.jitter.add(lateness)
            if lateness > late_ns:
                self.late_ticks += 1
            started = perf()
            tick = update(take(0.0), now())
            self.ticks += 1
            self.compute.add(perf() - started)
            if tick.torque is not None:
                self._publish(tick, tick.torque)

    def _publish(self, tick: Tick, torque: list[float]) -> None:
        if self._runner.estop_engaged:  # engaged during this tick: stop commanding within it
            return
        self._commands.put(
            JointCommand(
                seq=self._commands.next_seq(),
                stamp_ns=time.time_ns(),
                state_seq=tick.state_seq,
                effort=torque,
            )
        )
        self.latency.add(time.time_ns() - tick.state_stamp_ns)
        self.commands_sent += 1
        out = tick.output
        if not tick.stepped or out is None:
            return
        # Full rate only while someone (the recorder) listens; every n-th on the telemetry key.
        full = self._adaptation.matched
        view = self.commands_sent % self._telemetry_every == 0
        if full or view:
            payload = encode(
                out.message(
                    seq=self._adaptation.next_seq(),
                    stamp_ns=time.time_ns(),
                    state_seq=tick.state_seq,
                    torque=torque,
                )
            )
            if full:
                self._adaptation.put_raw(payload)
            if view:
                self._telemetry.put_raw(payload)


class Queries:
    """Handlers of the gains, limits and e-stop queryables (run on serve threads)."""

    def __init__(self, runner: Runner, timeout_s: float) -> None:
        self._runner = runner
        self._timeout_s = timeout_s

    def get_gains(self) -> Gains:
        return self._runner.gains

    def set_gains(self, gains: Gains) -> Ack | ErrorReply:
        change = self._runner.submit_gains(gains)
        if isinstance(change, ErrorReply):
            return change
        reply = self._await(change, "gains")
        if isinstance(reply, Ack):
            log.info(
                "gains revision %d in force from state seq %s",
                reply.revision,
                reply.applied_at_state_seq,
            )
        return reply

    def get_limits(self) -> LimitsReport:
        return LimitsReport(side="controller", limits=self._runner.limits)

    def set_limits(self, limits: SafetyLimits) -> Ack | ErrorReply:
        change = self._runner.submit_limits(limits)
        if isinstance(change, ErrorReply):
            return change
        reply = self._await(change, "limits")
        if isinstance(reply, Ack):
            log.info(
                "limits revision %d in force from state seq %s",
                reply.revision,
                reply.applied_at_state_seq,
            )
        return reply

    def _await(self, change: Change, what: str) -> Ack | ErrorReply:
        """Wait until the loop applied the change and handled a state with it.

        If the loop did not even apply it in time, take it back and refuse, so a client is
        never told 'refused' about a change that later lands. Applied but no state handled yet
        (no robot publishing, or the e-stop latched: in force from the re-arm at the reset):
        ack without applied_at_state_seq.
        """
        handled = change.handled.wait(self._timeout_s)
        if not handled and self._runner.withdraw(change):
            return ErrorReply(
                error="refused",
                detail=f"the control loop did not take the {what} within {self._timeout_s} s",
                side="controller",
            )
        return Ack(
            side="controller",
            revision=change.value.revision,
            applied_at_state_seq=change.state_seq,
            gains_applied=change.joint_gains,
        )

    def get_estop(self) -> EStopReport:
        r = self._runner
        return EStopReport(
            side="controller", engaged=r.estop_engaged, reason=r.estop_reason, source=r.estop_source
        )

    def set_estop(self, estop: EStop) -> Ack:
        self.on_estop(estop)
        return Ack(side="controller")

    def on_estop(self, estop: EStop) -> None:
        if estop.engaged:
            if not self._runner.estop_engaged:
                log.warning("e-stop engaged by %s: %s", estop.source, estop.reason)
            self._runner.engage(estop.reason, estop.source)
        elif self._runner.reset_estop(estop.reason, estop.source):
            log.warning("e-stop reset by %s: re-arming from K0, u0", estop.source)


def main(settings: ControllerSettings, stop: threading.Event) -> int:
    robot = settings.robot
    gains = preset(settings.preset)
    if settings.latch_posture:
        gains.q_desired = None
    # Baxter's inertias for a 7-joint preset; any arm is checked again on its description.
    refusal = (
        damping_refusal(gains.eta, gains.k_max, 1.0 / settings.rate_hz) if gains.n == 7 else None
    )
    if refusal is not None:
        log.error(
            "preset %s cannot run at %g Hz: %s", settings.preset, settings.rate_hz, refusal[1]
        )
        return 2
    rejects = RejectCounter("controller")
    runner = Runner(
        gains,
        SafetyLimits(),
        rejects,
        fault_after=settings.fault_after,
        reuse_state=settings.clock == "internal",
        period_s=1.0 / settings.rate_hz,
        described=True,
    )
    queries = Queries(runner, settings.change_timeout_s)
    mailbox: Latest[JointState | Rejected] = Latest()

    def on_state(sample: zenoh.Sample) -> None:
        # Rejected states go through the mailbox too: the loop counts them in arrival order
        # towards the fault threshold, and only the loop changes the lifecycle.
        replaced = mailbox.put(decode(JointState, sample.payload.to_bytes(), str(sample.encoding)))
        if replaced is not None:  # never reached the loop: still counted if it was bad
            runner.count_unseen(replaced, time.time_ns())

    io_scheduler = prioritise_io() if settings.realtime else ""  # Zenoh's threads inherit it
    with bus.Node.open(settings, stop=stop) as node:
        # QoS per key, why in docs/controller.md "One tick": a late command is superseded, not
        # queued; adaptation is built at full rate only while someone listens.
        commands = node.publisher(keys.joint_command(robot), JointCommand, CONTROL)
        adaptation = node.publisher(
            keys.adaptation(robot), AdaptationState, TELEMETRY, track_matching=True
        )
        telemetry = node.publisher(keys.telemetry(robot, "adaptation"), AdaptationState, TELEMETRY)
        status_pub = node.publisher(keys.status(robot, "controller"), ControllerStatus, STATUS)

        # A restarted controller must not command while an operator e-stop is latched.
        if (latched := latched_at_startup(node.session, robot)) is not None:
            runner.engage(latched.reason, latched.source)

        loop = ControlLoop(
            settings, runner, mailbox, commands, adaptation, telemetry, stop, io_scheduler
        )
        loop.thread.start()
        # Take states only once the loop is set up: the first one would go stale waiting.
        loop.started.wait(10.0)
        # ...and the robot's description asked: the first state may activate.
        runner.submit_description(fetch_description(node.session, robot))
        describing = threading.Thread(
            target=describe_loop, args=(node.session, robot, runner, stop), name="describe",
            daemon=True,
        )  # fmt: skip
        describing.start()
        node.raw_subscriber(keys.joint_state(robot), on_state)
        estop_sub = subscribe_engage(node.session, robot, queries.on_estop, rejects)
        node.own(f"subscriber {keys.estop(robot)}", estop_sub.undeclare)
        node.serve(
            keys.gains(robot), Gains, queries.get_gains, queries.set_gains, rejects, "controller"
        )
        node.serve(
            keys.limits(robot),
            SafetyLimits,
            queries.get_limits,
            queries.set_limits,
            rejects,
            "controller",
        )
        estop_serving = serve_estop(
            node.session, robot, queries.get_estop, queries.set_estop, rejects, "controller"
        )
        for stop_serving in estop_serving:
            node.own("estop queryable", stop_serving)
        node.token(keys.health(robot, "controller"))
        reporter = StatusReporter(settings, runner, loop, mailbox, rejects, status_pub)

        def stop_commanding() -> None:
            stop.set()
            loop.thread.join(timeout=0.5)
            reporter.publish()  # the final counts, while still on the bus

        # Owned last, so the node runs it first: stop commanding, then leave the bus.
        node.own("control loop", stop_commanding)
        log.info(
            "controller ready: robot %s, preset %s, %s clock at %g Hz",
            robot,
            settings.preset,
            settings.clock,
            settings.rate_hz,
        )
        print(f"controller ready on {keys.joint_state(robot)}", flush=True)

        reporter.publish()
        while not stop.wait(settings.status_period_s):
            reporter.publish()
    log.info("controller stopped after %d ticks, %d commands", loop.ticks, loop.commands_sent)
    return 0


class StatusReporter:
    def __init__(
        self,
        settings: ControllerSettings,
        runner: Runner,
        loop: ControlLoop,
        mailbox: Latest[JointState | Rejected],
        rejects: RejectCounter,
        publisher: Publisher[ControllerStatus],
    ) -> None:
        self._settings = settings
        self._runner = runner
        self._loop = loop
        self._mailbox = mailbox
        self._rejects = rejects
        self._pub = publisher
        self._last_ticks = 0
        self._last_ns = time.monotonic_ns()

    def publish(self) -> None:
        runner, loop = self._runner, self._loop
        now = time.monotonic_ns()
        ticks = loop.ticks
        elapsed_s = max((now - self._last_ns) / 1e9, 1e-9)
        rate = (ticks - self._last_ticks) / elapsed_s
        self._last_ticks, self._last_ns = ticks, now
        self._pub.put(
            ControllerStatus(
                seq=self._pub.next_seq(),
                stamp_ns=time.time_ns(),
                lifecycle=runner.lifecycle,
                lifecycle_reason=runner.lifecycle_reason[:200],
                estop_engaged=runner.estop_engaged,
                clock=self._settings.clock,
                period_s=runner.period_s,
                scheduler=loop.scheduler[:200],
                ticks=ticks,
                commands=loop.commands_sent,
                tick_rate_hz=rate,
                compute=loop.compute.summary(),
                latency=loop.latency.summary(),
                jitter=loop.jitter.summary(),
                deadline_misses=loop.deadline_misses,
                late_ticks=loop.late_ticks,
                states_skipped=self._mailbox.overwritten,
                rejected=self._rejects.snapshot(),
                gains_revision=runner.gains.revision,
                limits_revision=runner.limits.revision,
                last_state_seq=runner.last_state_seq,
                gains_target=runner.target_gains(),
                gains_applied=runner.applied_gains(),
                gains_settling=runner.settling,
                tank_level_j=runner.tank_level_j,
                tank_depleted=runner.tank_depleted,
                tank_depletions=runner.tank_depletions,
            )
        )
