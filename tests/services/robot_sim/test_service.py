"""``bioimp sim`` as a subprocess over a real Zenoh router, driven by a scripted controller."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest
import zenoh

from bioimp.runtime import bus
from schemas import keys
from schemas.codec import encode, encoding_of
from schemas.messages import (
    Ack,
    ErrorReply,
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
from schemas.robot import NEUTRAL_POSE
from schemas.status import RobotStatus
from tests.support import Proc, wait_until

ROBOT = "baxter-left"
Q0 = np.array(NEUTRAL_POSE)
STIFFNESS = np.array([150.0, 150.0, 60.0, 60.0, 15.0, 15.0, 5.0])
DAMPING = np.array([15.0, 12.0, 4.0, 4.0, 0.6, 0.6, 0.05])
QUERY_S = 10.0
"""Query timeout: generous, replies are prompt but CI machines can be very busy."""


def hold_neutral(state: JointState) -> list[float]:
    torque = STIFFNESS * (Q0 - np.array(state.position)) - DAMPING * np.array(state.velocity)
    return [float(t) for t in torque]


class ScriptedController:
    """Answers every JointState with ``policy(state)``; can fall silent or send bad commands."""

    def __init__(self, session: zenoh.Session, policy: Callable[[JointState], list[float]]) -> None:
        self.policy = policy
        self.states: list[JointState] = []
        self.silent = threading.Event()
        self._lock = threading.Lock()  # the publisher must not be undeclared while in use
        self.bad_payloads: list[Callable[[JointState], bytes]] = []
        self.pub = bus.Publisher(session, keys.joint_command(ROBOT), JointCommand, bus.CONTROL)
        self.sub = bus.subscribe(
            session, keys.joint_state(ROBOT), JointState, self._on_state, bus.RejectCounter("test")
        )

    def _on_state(self, state: JointState, _sample: zenoh.Sample) -> None:
        self.states.append(state)
        with self._lock:
            if self.silent.is_set():
                return
            for bad in self.bad_payloads:
                self.pub.put_raw(bad(state))
            self.pub.put(
                JointCommand(
                    seq=self.pub.next_seq(),
                    stamp_ns=time.time_ns(),
                    state_seq=state.seq,
                    effort=self.policy(state),
                )
            )

    def close(self) -> None:
        with self._lock:
            self.silent.set()
            self.sub.undeclare()
            self.pub.undeclare()


class StatusWatch:
    def __init__(self, session: zenoh.Session) -> None:
        self.statuses: list[RobotStatus] = []
        self.scenarios: list[ScenarioState] = []
        rejects = bus.RejectCounter("test")
        self._subs = [
            bus.subscribe(
                session,
                keys.status(ROBOT, "robot"),
                RobotStatus,
                lambda m, _s: self.statuses.append(m),
                rejects,
            ),
            bus.subscribe(
                session,
                keys.scenario(ROBOT),
                ScenarioState,
                lambda m, _s: self.scenarios.append(m),
                rejects,
            ),
        ]

    def latest(self) -> RobotStatus | None:
        return self.statuses[-1] if self.statuses else None

    def wait(
        self, condition: Callable[[RobotStatus], bool], what: str, timeout: float = 30.0
    ) -> RobotStatus:
        start = len(self.statuses)
        return wait_until(
            lambda: next((s for s in self.statuses[start:] if condition(s)), None), timeout, what
        )

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


@pytest.fixture
def controller_factory(session: zenoh.Session) -> Iterator[Callable[..., ScriptedController]]:
    made: list[ScriptedController] = []

    def make(policy: Callable[[JointState], list[float]] = hold_neutral) -> ScriptedController:
        made.append(ScriptedController(session, policy))
        return made[-1]

    yield make
    for c in made:
        c.close()


@pytest.fixture
def watch(session: zenoh.Session) -> Iterator[StatusWatch]:
    w = StatusWatch(session)
    yield w
    w.close()


def sim(procs: Callable[..., Proc], router: str, *args: str, name: str = "sim") -> Proc:
    return procs("sim", "--connect", router, "--robot", ROBOT, *args, name=name)


def stream(states: list[JointState]) -> list[tuple[object, ...]]:
    """The stream without stamps, one entry per seq (state 0 may be re-sent before a start)."""
    seen: dict[int, tuple[object, ...]] = {}
    for s in states:
        seen.setdefault(s.seq, (s.seq, s.sim_time, *s.position, *s.velocity, *s.effort))
    return [seen[k] for k in sorted(seen)]


def test_lockstep_streams_are_identical_for_the_same_seed(
    procs: Callable[..., Proc], router: str, controller_factory: Callable[..., ScriptedController]
) -> None:
    # Sawing: its partner (seeded pull strengths) starts at 1 s, so a short run covers it.
    # Different seeds differing is checked in-process (test_core): the transport adds nothing.
    streams = []
    for run in range(2):
        controller = controller_factory()
        proc = sim(
            procs,
            router,
            "--clock",
            "lockstep",
            "--scenario",
            "sawing",
            "--seed",
            "5",
            "--duration-s",
            "1.3",
            "--lockstep-timeout-s",
            "5",
            name=f"sim-{run}",
        )
        wait_until(lambda p=proc: not p.alive(), 180, "the lockstep run to finish")
        assert proc.stop() == 0, proc.output[-2000:]
        controller.silent.set()
        streams.append(stream(controller.states))
        assert [s[0] for s in streams[-1]] == list(range(1301)), "every state, in order"
    assert streams[0] == streams[1], "same seed: bit-identical JointState streams"
    moved = np.abs(np.array([s[2:9] for s in streams[0][1001:]]) - Q0).max()
    assert moved > 1e-4, "the partner was pulling the saw by the end"


def test_a_torque_step_command_reaches_the_joints_no_faster_than_effort_rate_max(
    procs: Callable[..., Proc],
    router: str,
    session: zenoh.Session,
    controller_factory: Callable[..., ScriptedController],
) -> None:
    # A torque step up at state 50 and down at 250. Without the gravity channel
    # JointState.effort is exactly the command channel's torque.
    proc = sim(
        procs, router, "--clock", "lockstep", "--no-gravity-compensation", "--duration-s", "0.5"
    )
    limits = SafetyLimits(effort_rate_max=[500.0] * 4 + [100.0] * 3, revision=7)
    acks = wait_until(
        lambda: [r for r in bus.query(session, keys.limits(ROBOT), Ack, limits) if r.value],
        60,
        "the sim's limits queryable",
    )
    assert acks[0].value == Ack(side="robot", revision=7, applied_at_state_seq=0)
    up = np.array([30.0, 30.0, -20.0, 20.0, 10.0, -10.0, 5.0])
    controller = controller_factory(
        lambda state: [0.0] * 7 if state.seq < 50 else list(up if state.seq < 250 else -up)
    )
    wait_until(lambda: not proc.alive(), 120, "the lockstep run to finish")
    assert proc.stop() == 0, proc.output[-2000:]
    by_seq = {s.seq: s.effort for s in controller.states}  # state 0 may have been re-sent
    efforts = np.array([by_seq[seq] for seq in sorted(by_seq)])
    assert len(efforts) == 501
    per_step = np.array(limits.effort_rate_max) * 0.001
    assert np.all(np.abs(np.diff(efforts, axis=0)) <= per_step + 1e-9)
    # The steps were large enough for the limit to act on every joint. (The arm, without its
    # gravity channel, also falls into the overspeed brake: limited all the same.)
    assert np.abs(np.diff(efforts, axis=0)).max(axis=0) == pytest.approx(per_step)


def test_bad_commands_are_rejected_counted_and_never_reach_a_joint(
    procs: Callable[..., Proc],
    router: str,
    controller_factory: Callable[..., ScriptedController],
    watch: StatusWatch,
) -> None:
    def command(state: JointState, **fields: object) -> bytes:
        good = {"seq": 0, "stamp_ns": 0, "state_seq": state.seq, "mode": "torque"}
        good["effort"] = [40.0] * 7
        return JointCommand.model_construct(**{**good, **fields}).model_dump_json().encode()

    controller = controller_factory(lambda _state: [0.0] * 7)
    controller.bad_payloads = [
        lambda s: command(s).replace(b"40.0", b"NaN", 1),
        lambda s: command(s, effort=[40.0] * 6),
        lambda s: command(s, mode="position"),
        lambda s: command(s, state_seq=s.seq + 1000),
        lambda _s: b"{not json",
    ]
    proc = sim(procs, router, "--clock", "lockstep", "--lockstep-timeout-s", "1")
    status = watch.wait(
        lambda s: s.steps > 20 and len(s.rejected) >= 5,
        "the sim to count every kind of bad command",
        timeout=90,
    )
    assert {"non_finite", "wrong_length", "wrong_mode", "unknown_state_seq", "malformed"} <= set(
        status.rejected
    ), status.rejected
    assert status.mode == "torque"
    positions = np.array([s.position for s in controller.states])
    assert np.abs(positions - Q0).max() < 1e-3, "only the zero commands reached the joints"
    assert proc.alive()


def test_realtime_watchdog_estop_limits_and_perturbation(
    procs: Callable[..., Proc],
    router: str,
    session: zenoh.Session,
    controller_factory: Callable[..., ScriptedController],
    watch: StatusWatch,
) -> None:
    controller = controller_factory()
    proc = sim(procs, router, "--clock", "realtime")
    proc.wait_output("sim ready", timeout=60)
    wait_until(lambda: bus.alive(session, keys.health(ROBOT, "robot")), 30, "health/robot")

    # Limits: the robot side reports, adopts the proposed revision and refuses invalid ones.
    (report,) = bus.query(session, keys.limits(ROBOT), LimitsReport, timeout=QUERY_S)
    assert report.value is not None and report.value.side == "robot"
    # A generous command timeout: on a loaded CI machine the scripted controller's answers can
    # be tens of ms late, and then (rightly) count as stale.
    proposed = SafetyLimits(command_timeout_s=0.5, effort_max=[40.0] * 4 + [10.0] * 3, revision=3)
    (ack,) = bus.query(session, keys.limits(ROBOT), Ack, proposed, timeout=QUERY_S)
    assert ack.value is not None and ack.value.side == "robot" and ack.value.revision == 3
    invalid = encode(proposed).replace(b"40.0", b"60.0", 1)
    replies = list(session.get(keys.limits(ROBOT), payload=invalid, timeout=QUERY_S))
    assert len(replies) == 1 and replies[0].err is not None
    error = ErrorReply.model_validate_json(replies[0].err.payload.to_bytes())
    assert error.error == "validation" and "effort_max" in error.detail
    watch.wait(lambda s: s.limits_revision == 3, "limits revision 3 in status")
    watch.wait(lambda s: s.mode == "torque" and s.clock == "realtime", "torque mode")

    # Perturbation on a real link is applied; on an unknown one it is refused and counted.
    perturb = bus.Publisher(session, keys.perturb(ROBOT), Perturbation, bus.TELEMETRY)
    wrench = dict(force=Vec3(y=30.0), duration_s=0.5)
    perturb.put(Perturbation(seq=0, stamp_ns=time.time_ns(), link="left_wrist", **wrench))
    perturb.put(Perturbation(seq=1, stamp_ns=time.time_ns(), link="no_such_link", **wrench))
    wait_until(lambda: any(s.perturbation_active for s in watch.scenarios), 30, "a perturbation")
    watch.wait(lambda s: s.rejected.get("unknown_link") == 1, "the unknown link refused")

    # Watchdog: silence -> safe mode; fresh commands -> torque again.
    controller.silent.set()
    status = watch.wait(lambda s: s.mode == "safe", "safe mode after silence")
    assert status.watchdog_trips >= 1
    controller.silent.clear()
    watch.wait(lambda s: s.mode == "torque", "torque mode on fresh commands")

    # E-stop: latched whatever the commands, reported on get, reset by a set.
    estop = bus.Publisher(session, keys.estop(ROBOT), EStop, bus.SAFETY)
    estop.put(EStop(seq=0, stamp_ns=time.time_ns(), engaged=True, reason="test", source="pytest"))
    watch.wait(lambda s: s.mode == "estop" and s.estop_engaged, "e-stop mode")
    (report,) = bus.query(session, keys.estop(ROBOT), EStopReport, timeout=QUERY_S)
    assert report.value == EStopReport(side="robot", engaged=True, reason="test", source="pytest")
    watch.wait(lambda s: True, "one more status")
    watch.wait(lambda s: s.mode == "estop", "still latched while commands keep coming")
    reset = EStop(seq=1, stamp_ns=time.time_ns(), engaged=False, source="pytest")
    (ack,) = bus.query(session, keys.estop_reset(ROBOT), Ack, reset, timeout=QUERY_S)
    assert ack.value == Ack(side="robot")
    watch.wait(lambda s: s.mode == "torque" and not s.estop_engaged, "torque after reset")

    final = watch.latest()
    assert final is not None and final.steps > 0 and final.real_time_factor is not None
    assert final.lateness.count > 0
    for pub in (perturb, estop):
        pub.undeclare()
    assert proc.stop() == 0, "SIGTERM stops the sim cleanly"


def test_a_sim_started_under_an_engaged_estop_holds_and_applies_no_command(
    procs: Callable[..., Proc],
    router: str,
    session: zenoh.Session,
    controller_factory: Callable[..., ScriptedController],
    watch: StatusWatch,
) -> None:
    """An operator's e-stop is latched before the sim starts (served here as the supervisor
    serves its latch): the sim starts latched, and a controller pushing hard moves nothing."""
    operator = {"engaged": True}

    def operator_set(estop: EStop) -> Ack:
        operator["engaged"] = estop.engaged
        return Ack(side="supervisor")

    stop_operator = bus.serve(
        session,
        keys.estop(ROBOT),
        EStop,
        lambda: EStopReport(side="supervisor", engaged=operator["engaged"], reason="maintenance"),
        operator_set,
        bus.RejectCounter("operator"),
        "supervisor",
    )
    push = [10.0] * 4 + [5.0] * 3
    controller = controller_factory(lambda _state: push)
    try:
        proc = sim(procs, router, "--clock", "realtime")
        first = wait_until(lambda: watch.statuses and watch.statuses[0], 90, "a first status")
        assert first.estop_engaged and first.mode == "estop", first
        replies = bus.query(session, keys.estop(ROBOT), EStopReport, timeout=QUERY_S)
        (report,) = [r.value for r in replies if r.value is not None and r.value.side == "robot"]
        assert report.engaged and report.reason == "latched at startup (supervisor): maintenance"
        wait_until(lambda: len(controller.states) > 1000, 60, "1 s of states answered")
        assert all(s.mode == "estop" and s.estop_engaged for s in watch.statuses)
        held = np.array([s.position for s in controller.states])
        assert np.abs(held - Q0).max() < 0.01, "the commands moved the arm through the e-stop"

        # Released, the same commands move the arm at once: they would have while latched.
        reset = EStop(seq=0, stamp_ns=time.time_ns(), engaged=False, source="pytest")
        acks = bus.query(session, keys.estop_reset(ROBOT), Ack, reset, timeout=QUERY_S)
        assert {a.value.side for a in acks if a.value} == {"robot"}
        wait_until(
            lambda: np.abs(np.array(controller.states[-1].position) - Q0).max() > 0.05,
            30,
            "the released arm to move under the commands",
        )
        assert proc.alive()
    finally:
        stop_operator()


def test_cli_help_explains_every_option(procs: Callable[..., Proc]) -> None:
    proc = procs("sim", "--help", name="help")
    wait_until(lambda: not proc.alive(), 60, "sim --help")
    text = proc.output
    for option in (
        "--scenario",
        "--clock",
        "--duration-s",
        "--seed",
        "--gui",
        "--no-gravity-compensation",
        "--saw-frequency-hz",
        "--lockstep-timeout-s",
        "--effects",
        "--connect",
    ):
        assert option in text
    assert encoding_of(JointState) == "application/json;bioimp/JointState"
