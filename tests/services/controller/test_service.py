"""The controller as a subprocess, against a scripted robot side, through a real Zenoh router.

Every command is checked against ``Algorithm1`` below: the paper's Algorithm 1 written again,
independently of services/controller/law.py (numpy, whole vectors at a time).
"""

from __future__ import annotations

import math
import signal
import threading
import time
from collections.abc import Callable

import numpy as np
import pytest
import zenoh

from bioimp.runtime.bus import QueryReply, alive, query, serve
from bioimp.runtime.rejects import RejectCounter
from schemas import keys
from schemas.messages import (
    Ack,
    EStop,
    EStopReport,
    Gains,
    JointCommand,
    JointState,
    LimitsReport,
    SafetyLimits,
    Tank,
)
from schemas.presets import DEFAULT_ETA, preset
from schemas.robot import EFFORT_LIMIT, EFFORT_RATE_LIMIT, NEUTRAL_POSE
from services.controller.runner import POSTURE_RATE
from tests.services.controller.conftest import FAST_STATUS, ROBOT, RobotSide
from tests.support import Proc, wait_until

TOLERANCE = 1e-9
CAPS = np.array(EFFORT_LIMIT)


class Algorithm1:
    """Algorithm 1 (eqs. 2-18) per tick, plus the controller's saturation to the limits:
    at most effort_rate_max (1000 Nm/s) x the period from the last command, then the caps."""

    def __init__(self, gains: Gains, caps: tuple[float, ...] = EFFORT_LIMIT) -> None:
        self.K = np.zeros(7)  # K^0 = 0
        self.u = np.zeros(7)  # u^0 = 0
        self.caps = np.array(caps)
        self.last = np.zeros(7)  # tau^0 = 0: the rate limit's first reference
        self.rate = np.array(EFFORT_RATE_LIMIT)
        self.ticks = 0
        self.use(gains)

    def use(self, gains: Gains, q0: list[float] | None = None) -> None:
        self.g = gains
        self.q0 = np.array(q0 if q0 is not None else gains.q_desired)
        self.k_min, self.k_max = np.array(gains.k_min), np.array(gains.k_max)
        if self.ticks:  # gains swapped mid-run keep K, within the new range
            self.K = np.clip(self.K, self.k_min, self.k_max)

    def step(self, q: list[float], qd: list[float], periods: int = 1) -> np.ndarray:
        """One tick; ``periods`` > 1: a tick after lost states, stepped over that many
        periods (docs/controller.md: u exactly, c^r u + alpha eps (1 - c^r) / (1 - c))."""
        g = self.g
        e = self.q0 - np.array(q)  # (4)
        e_dot = np.array(g.qd_desired) - np.array(qd)
        eps = g.pi * (e + g.delta * e_dot)  # (8)
        gamma = g.a / (1.0 + g.b * np.abs(eps))  # (16)
        if periods == 1:
            self.u = self.u + np.array(g.alpha) * eps - np.exp(-np.abs(eps)) * self.u  # (15)
        else:
            c = 1.0 - np.exp(-np.abs(eps))
            self.u = c**periods * self.u + np.array(g.alpha) * eps * (1 - c**periods) / (1 - c)
        self.K = np.clip(
            self.K + periods * (np.array(g.beta) * np.abs(eps) - gamma), self.k_min, self.k_max
        )  # (17, 18)
        damping = np.array(g.eta) * np.sqrt(self.K)
        self.ticks += 1
        tau = self.u + self.K * e + damping * e_dot  # (2), (3)
        change = self.rate * 0.001 * periods
        tau = np.clip(tau, self.last - change, self.last + change)
        self.last = np.clip(tau, -self.caps, self.caps)
        return self.last


def trajectory(n: int, around: tuple[float, ...] = NEUTRAL_POSE) -> tuple[list[float], list[float]]:
    """A posture wandering 0.08 rad around ``around``, different on every joint."""
    t = 0.004 * n
    position = [q + 0.08 * math.sin(3.0 * t + i) for i, q in enumerate(around)]
    velocity = [0.24 * math.cos(3.0 * t + i) for i in range(7)]
    return position, velocity


def assert_matches(command: JointCommand, expected: np.ndarray, state: JointState) -> None:
    assert command.state_seq == state.seq
    assert np.allclose(command.effort, expected, rtol=0.0, atol=TOLERANCE), (
        f"state {state.seq}: commanded {command.effort}, Algorithm 1 gives {expected.tolist()}"
    )


def in_background(fn: Callable[[], list[QueryReply]]) -> tuple[threading.Thread, list[QueryReply]]:
    result: list[QueryReply] = []
    thread = threading.Thread(target=lambda: result.extend(fn()))
    thread.start()
    return thread, result


def only(replies: list[QueryReply]) -> QueryReply:
    assert len(replies) == 1, replies
    return replies[0]


def test_commands_follow_algorithm_1_and_changes_land_between_ticks(
    start_controller: Callable[..., Proc], robot_side: RobotSide, session: zenoh.Session
) -> None:
    proc = start_controller()
    health = keys.health(ROBOT, "controller")
    assert alive(session, health) == [health]
    gains_key, limits_key = keys.gains(ROBOT), keys.limits(ROBOT)
    assert only(query(session, gains_key, Gains)).value == preset("disturbance")

    run: list[tuple[JointState, JointCommand]] = []
    n = 0

    def step_while(busy: Callable[[], bool], at_least: int) -> None:
        nonlocal n
        end = n + at_least
        while busy() or n < end:
            run.append(robot_side.step(*trajectory(n)))
            n += 1

    step_while(lambda: False, 100)
    # The sawing gains at this run's posture: a farther q_desired is walked to (test_runner).
    sawing_here = preset("sawing").model_copy(update={"q_desired": list(NEUTRAL_POSE)})
    # immediate: the oracle switches gains on one tick (the smoothing filter: test_runner)
    sawing = sawing_here.model_copy(update={"expected_revision": 0, "immediate": True})
    thread, replies = in_background(lambda: query(session, gains_key, Ack, sawing, timeout=5))
    step_while(thread.is_alive, 20)
    ack = only(replies).value
    assert ack is not None
    assert (ack.side, ack.revision) == ("controller", 1)
    assert ack.gains_applied is not None and ack.gains_applied.beta == sawing.beta  # immediate
    switch = ack.applied_at_state_seq
    assert switch is not None and 100 <= switch < n

    # Refusals change nothing: a rule broken on a field, a range rule, a stale revision.
    negative_alpha = preset("sawing").model_copy(update={"alpha": [-1.0] * 7})
    error = only(query(session, gains_key, Ack, negative_alpha)).error
    assert error is not None and error.error == "validation" and "alpha" in error.detail
    inverted = preset("sawing").model_copy(update={"k_min": [150.0] * 7})
    error = only(query(session, gains_key, Ack, inverted)).error
    assert error is not None and error.error == "validation" and "k_min" in error.detail
    stale = preset("disturbance").model_copy(update={"expected_revision": 0})
    error = only(query(session, gains_key, Ack, stale)).error
    assert error is not None and error.error == "revision_conflict"
    assert only(query(session, gains_key, Gains)).value == sawing_here.model_copy(
        update={"revision": 1}
    )
    step_while(lambda: False, 30)

    tight = SafetyLimits(effort_max=[0.4] * 7, revision=7)
    thread, replies = in_background(lambda: query(session, limits_key, Ack, tight, timeout=5))
    step_while(thread.is_alive, 30)
    limits_ack = only(replies).value
    assert limits_ack is not None and limits_ack.revision == 7
    saturate_from = limits_ack.applied_at_state_seq
    assert saturate_from is not None
    # Limits for another arm's n are refused (the caps are the description's to check).
    six = {f: [1.0] * 6 for f in ("effort_max", "effort_rate_max", "velocity_max")}
    wrong_n = SafetyLimits(**six, position_min=[-1.0] * 6, position_max=[1.0] * 6)
    error = only(query(session, limits_key, Ack, wrong_n)).error
    assert error is not None and error.error == "validation" and "effort_max" in error.detail
    assert only(query(session, limits_key, LimitsReport)).value == LimitsReport(
        side="controller", limits=tight
    )

    reference, never_switched = Algorithm1(preset("disturbance")), Algorithm1(preset("disturbance"))
    for state, command in run:
        if state.seq == switch:
            reference.use(sawing_here)
            untorn = never_switched.step(state.position, state.velocity)
        if state.seq == saturate_from:
            reference.caps = np.array(tight.effort_max)
        assert_matches(command, reference.step(state.position, state.velocity), state)
    assert not np.allclose(untorn, run[switch][1].effort, atol=1e-6), "the switch must be visible"
    assert all(abs(t) <= 0.4 for state, c in run if state.seq >= saturate_from for t in c.effort)
    last_state = run[-1][0]
    adaptation = robot_side.wait_adaptation(last_state.seq)
    assert np.allclose(adaptation.stiffness, reference.K, atol=TOLERANCE)
    assert adaptation.torque == run[-1][1].effort

    status = robot_side.wait_status(
        lambda s: s.lifecycle == "faulted", what="faulted after the robot stops"
    )
    assert status.last_state_seq == last_state.seq
    assert status.gains_revision == 1 and status.limits_revision == 7
    assert status.rejected.get("validation") == 3  # the three refused sets
    assert status.commands >= len(run) and status.ticks >= len(run)

    proc.signal(signal.SIGTERM)
    assert proc.popen.wait(5) == 0
    assert alive(session, health) == []


def test_stale_nan_wrong_length_and_backwards_states_command_nothing(
    start_controller: Callable[..., Proc], robot_side: RobotSide, session: zenoh.Session
) -> None:
    proc = start_controller("--fault-after", "3", *FAST_STATUS)
    # A generous timeout: only the states made stale on purpose may count as stale.
    patient = SafetyLimits(state_timeout_s=1.0, revision=1)
    assert only(query(session, keys.limits(ROBOT), Ack, patient, timeout=5)).value is not None
    reference = Algorithm1(preset("disturbance"))
    n = 0
    last_good: int | None = None

    def good_step() -> JointCommand:
        """A good state; after bad ones (each took a seq) the law steps over the periods
        they stood for."""
        nonlocal n, last_good
        state, command = robot_side.step(*trajectory(n))
        periods = 1 if last_good is None else state.seq - last_good
        expected = reference.step(state.position, state.velocity, periods)
        assert_matches(command, expected, state)
        n += 1
        last_good = state.seq
        return command

    for _ in range(10):
        good_step()
    position, velocity = trajectory(n)
    rejected: dict[str, int] = {}

    def bad(reason: str, publish: Callable[[], int]) -> int:
        """Publish one bad state and wait until the controller counted it (the one-slot
        hand-off would let a state published right behind it replace it unseen)."""
        seq = publish()
        rejected[reason] = rejected.get(reason, 0) + 1
        robot_side.wait_status(lambda s: s.rejected == rejected, what=f"{reason} counted")
        return seq

    def stale() -> int:
        return robot_side.publish(robot_side.state(position, velocity, stamp_ns=1)).seq

    bad_seqs = []
    for reason, publish in [
        ("stale", stale),
        (
            "validation",
            lambda: robot_side.publish_raw({"position": [math.nan] * 7, "velocity": velocity}),
        ),
        (
            "validation",
            lambda: robot_side.publish_raw({"position": position[:6], "velocity": velocity}),
        ),
    ]:
        bad_seqs.append(bad(reason, publish))
        good_step()
    backwards = bad(
        "seq_backwards", lambda: robot_side.publish(robot_side.state(position, velocity, seq=3)).seq
    )
    last = good_step()
    assert all(robot_side.command_for(seq) is None for seq in bad_seqs)
    assert (
        sum(c.state_seq == backwards for c in robot_side.commands) == 1
    )  # the original seq 3 only
    robot_side.wait_status(lambda s: s.last_state_seq == last.state_seq)
    assert not any(s.lifecycle == "faulted" for s in robot_side.statuses)  # never 3 in a row

    for _ in range(3):
        bad("stale", stale)
    faulted = robot_side.wait_status(lambda s: s.lifecycle == "faulted", what="faulted")
    assert "3 bad states in a row" in faulted.lifecycle_reason
    assert faulted.rejected == {"stale": 4, "validation": 2, "seq_backwards": 1}
    last_good = None  # re-activated: the first step is one period, however long the fault
    recovered = good_step()  # a fresh good state: commanded again, K and u kept
    robot_side.wait_status(
        lambda s: s.last_state_seq == recovered.state_seq and s.lifecycle != "faulted",
        what="out of faulted",
    )
    assert proc.alive()


def test_estop_stops_commanding_and_reset_rearms_from_zero(
    start_controller: Callable[..., Proc], robot_side: RobotSide, session: zenoh.Session
) -> None:
    estop_key = keys.estop(ROBOT)
    # An operator's e-stop is latched before the controller starts (served here as the
    # supervisor would): the controller must start stopped.
    operator = {"engaged": True}

    def operator_set(estop: EStop) -> Ack:
        operator["engaged"] = estop.engaged
        return Ack(side="supervisor")

    stop_operator = serve(
        session,
        estop_key,
        EStop,
        lambda: EStopReport(side="supervisor", engaged=operator["engaged"], reason="maintenance"),
        operator_set,
        RejectCounter("operator"),
        "supervisor",
    )
    start_controller("--latch-posture", *FAST_STATUS)

    def controller_report() -> EStopReport | None:
        replies = query(session, estop_key, EStopReport)
        return next((r.value for r in replies if r.value and r.value.side == "controller"), None)

    def reset() -> None:
        clear = EStop(
            seq=0, stamp_ns=time.time_ns(), engaged=False, reason="clear", source="pytest"
        )
        # Anyone may write the estop key (the router lets every identity engage), so a
        # reset there is refused, published or asked: only estop/reset resets.
        robot_side.estops.put(clear.model_copy(update={"seq": robot_side.estops.next_seq()}))
        robot_side.wait_status(
            lambda s: s.rejected.get("reset_by_put", 0) >= 1 and s.estop_engaged,
            what="a published reset counted and ignored",
        )
        refused = [r.error for r in query(session, estop_key, Ack, clear) if r.error]
        assert [(e.side, e.error) for e in refused] == [("controller", "refused")], refused
        assert controller_report() is not None and controller_report().engaged  # type: ignore[union-attr]
        acks = {
            r.value.side for r in query(session, keys.estop_reset(ROBOT), Ack, clear) if r.value
        }
        assert "controller" in acks
        assert controller_report() == EStopReport(
            side="controller", engaged=False, reason="clear", source="pytest"
        )

    def ignored_while_engaged(n: int) -> None:
        state = robot_side.publish(robot_side.state(*trajectory(n)))
        robot_side.wait_status(
            lambda s: (
                s.last_state_seq == state.seq and s.estop_engaged and s.lifecycle == "inactive"
            ),
            what="the state during the e-stop handled",
        )
        assert robot_side.command_for(state.seq) is None

    report = controller_report()
    assert report is not None and report.engaged and "maintenance" in report.reason
    ignored_while_engaged(0)
    assert robot_side.commands == []
    reset()
    stop_operator()

    first = trajectory(1)[0]
    reference = Algorithm1(preset("disturbance"))
    reference.use(preset("disturbance"), q0=first)  # latched at activation
    for n in range(1, 31):
        state, command = robot_side.step(*trajectory(n))
        assert_matches(command, reference.step(state.position, state.velocity), state)
    last_commanded = state.seq

    robot_side.estops.put(
        EStop(
            seq=robot_side.estops.next_seq(),
            stamp_ns=time.time_ns(),
            engaged=True,
            reason="test",
            source="pytest",
        )
    )
    latched = wait_until(
        lambda: (r := controller_report()) and r.engaged and r, 5, "e-stop latched"
    )
    assert latched == EStopReport(side="controller", engaged=True, reason="test", source="pytest")
    ignored_while_engaged(31)
    assert robot_side.commands[-1].state_seq == last_commanded
    reset()

    elsewhere = tuple(q + 0.2 for q in NEUTRAL_POSE)
    rearmed = Algorithm1(preset("disturbance"))  # K0 = 0, u0 = 0 again
    rearmed.use(preset("disturbance"), q0=trajectory(0, elsewhere)[0])  # latched afresh
    for n in range(20):
        state, command = robot_side.step(*trajectory(n, elsewhere))
        assert_matches(command, rearmed.step(state.position, state.velocity), state)
    adaptation = robot_side.wait_adaptation(state.seq)
    assert adaptation.q_desired == trajectory(0, elsewhere)[0]


def test_internal_clock_keeps_commanding_from_a_slower_robot_and_stops_without_it(
    start_controller: Callable[..., Proc], robot_side: RobotSide, session: zenoh.Session
) -> None:
    start_controller("--clock", "internal", "--rate-hz", "1000", *FAST_STATUS)
    # 0.5 s rather than 50 ms: on a loaded test machine the controller may be slow to take a
    # state, and it would be stale by then. Reuse is the same either way.
    patient = SafetyLimits(state_timeout_s=0.5, revision=1)
    assert only(query(session, keys.limits(ROBOT), Ack, patient, timeout=5)).value is not None
    published: list[JointState] = []

    def answers(seq: int) -> int:
        return sum(1 for c in list(robot_side.commands) if c.state_seq == seq)

    # The robot sends its next state only once the current one was answered three times: the
    # internal clock must keep ticking on a held state, however fast this machine is.
    for n in range(20):
        state = robot_side.publish(robot_side.state(*trajectory(n)))
        published.append(state)
        wait_until(lambda s=state.seq: answers(s) >= 3, 10, f"3 commands for state {state.seq}")
    last = published[-1].seq

    commands = list(robot_side.commands)
    seqs = [c.state_seq for c in commands]
    assert set(seqs) <= {s.seq for s in published}
    assert seqs == sorted(seqs)  # always the freshest state, never an older one
    # Reusing a state is still a tick: the law steps, so the torque moves. (Compared on each
    # state's first two ticks: u converges geometrically while a state is held.)
    first_two: dict[int, list[JointCommand]] = {}
    for command in commands:
        first_two.setdefault(command.state_seq, []).append(command)
    pairs = [c[:2] for c in first_two.values()]
    assert len(pairs) == len(published) and all(a.effort != b.effort for a, b in pairs)

    stopped = robot_side.wait_status(
        lambda s: s.lifecycle == "faulted", what="faulted without states"
    )
    assert stopped.clock == "internal" and stopped.last_state_seq == last
    received = len(robot_side.commands)
    later = robot_side.wait_status(lambda s: s.seq > stopped.seq, what="a later status")
    assert later.commands == stopped.commands and len(robot_side.commands) == received
    assert later.ticks > stopped.ticks  # the timer keeps ticking, commanding nothing
    assert later.jitter.count > 0 and later.scheduler


def test_a_step_in_k_reaches_the_commands_no_faster_than_effort_rate_max(
    start_controller: Callable[..., Proc], robot_side: RobotSide, session: zenoh.Session
) -> None:
    start_controller()
    limits = SafetyLimits(effort_rate_max=[500.0] * 4 + [100.0] * 3, revision=3)
    ack = only(query(session, keys.limits(ROBOT), Ack, limits, timeout=5)).value
    assert ack is not None and (ack.side, ack.revision) == ("controller", 3)
    off = [
        q - d for q, d in zip(NEUTRAL_POSE, (0.1, -0.1, 0.1, -0.1, 0.05, -0.05, 0.02), strict=True)
    ]
    still = [0.0] * 7
    run = [robot_side.step(off, still) for _ in range(30)]
    # K from ~5 to 300 Nm/rad at once (k_min = k_max = 300, immediate): tau = K e steps by ~30 Nm.
    stiff = preset("disturbance").model_copy(
        update={"k_min": [300.0] * 7, "k_max": [300.0] * 7, "immediate": True}
    )
    thread, replies = in_background(
        lambda: query(session, keys.gains(ROBOT), Ack, stiff, timeout=5)
    )
    while thread.is_alive() or len(run) < 230:
        run.append(robot_side.step(off, still))
    assert only(replies).value is not None
    efforts = np.array([command.effort for _, command in run])
    per_tick = np.array(limits.effort_rate_max) * 0.001
    assert np.all(np.abs(np.diff(efforts, axis=0)) <= per_tick + 1e-9)
    assert np.abs(np.diff(efforts, axis=0)).max(axis=0) == pytest.approx(per_tick)
    # Delayed, not lost: the last command is the law's torque (within the caps).
    last_state, last_command = run[-1]
    a = robot_side.wait_adaptation(last_state.seq)
    law = np.array(a.feedforward) + np.array(a.stiffness) * np.array(a.error)
    np.testing.assert_allclose(last_command.effort, np.clip(law, -CAPS, CAPS), atol=1e-9)
    assert a.stiffness == [300.0] * 7 and a.torque == last_command.effort


def test_a_gains_set_moves_the_law_to_its_values_through_the_filter(
    start_controller: Callable[..., Proc], robot_side: RobotSide, session: zenoh.Session
) -> None:
    start_controller(*FAST_STATUS)
    off = [q - 0.02 for q in NEUTRAL_POSE]
    still = [0.0] * 7
    run = [robot_side.step(off, still) for _ in range(20)]
    stiff = preset("disturbance").model_copy(
        update={"k_min": [100.0] * 7, "k_max": [200.0] * 7, "smoothing_s": 0.1}
    )
    thread, replies = in_background(
        lambda: query(session, keys.gains(ROBOT), Ack, stiff, timeout=5)
    )
    while thread.is_alive() or len(run) < 40:
        run.append(robot_side.step(off, still))
    ack = only(replies).value
    assert ack is not None and ack.gains_applied is not None and ack.applied_at_state_seq
    share = -math.expm1(-0.001 / 0.1)
    assert ack.gains_applied.k_min == pytest.approx([5.0 + 95.0 * share] * 7, rel=1e-9)
    mid = robot_side.wait_status(lambda s: s.gains_settling and s.gains_revision == 1)
    assert mid.gains_target is not None and mid.gains_target.k_min == [100.0] * 7
    while True:  # the robot keeps stepping until the controller reports the target reached
        run.append(robot_side.step(off, still))
        done = robot_side.statuses[-1]
        if not done.gains_settling and done.gains_revision == 1:
            break
        assert len(run) < 20_000, "the filter settles within ~1.4 s (14 time constants)"
    assert done.gains_applied == done.gains_target
    stiffness = [robot_side.wait_adaptation(s.seq).stiffness[0] for s, _ in run]
    steps = np.abs(np.diff(stiffness))
    assert steps.max() <= 95.0 * share + 1e-9, "K follows the rising K_min, never jumps"
    assert stiffness[-1] == 100.0


def test_gains_with_unstable_damping_are_refused_naming_the_field(
    start_controller: Callable[..., Proc],
    procs: Callable[..., Proc],
    router: str,
    robot_side: RobotSide,
    session: zenoh.Session,
) -> None:
    start_controller(*FAST_STATUS)
    for _ in range(5):
        robot_side.step(list(NEUTRAL_POSE), [0.0] * 7)
    # W2: eta 0.2 with K_max 200 is D = 2.8 Nm s/rad, D T / I = 3.7 at 1 kHz.
    ringing = preset("disturbance").model_copy(update={"eta": list(DEFAULT_ETA[:6]) + [0.2]})
    error = only(query(session, keys.gains(ROBOT), Ack, ringing)).error
    assert error is not None and (error.error, error.field, error.side) == (
        "unstable",
        "eta.6",
        "controller",
    )
    assert "joint w2" in error.detail and "1000 Hz" in error.detail
    assert only(query(session, keys.gains(ROBOT), Gains)).value == preset("disturbance")
    status = robot_side.wait_status(lambda s: s.rejected.get("unstable") == 1)
    assert status.period_s == 0.001 and status.gains_revision == 0
    # The same preset the paper runs at 1 kHz cannot start at 250 Hz (E0: D T / I = 2.5).
    slow = procs(
        "controller", "--connect", router, "--robot", "slow", "--rate-hz", "250", name="slow"
    )
    wait_until(lambda: not slow.alive(), 60, "the 250 Hz controller to refuse")
    output = slow.output
    assert slow.stop() == 2
    assert "preset disturbance cannot run at 250 Hz" in output and "joint e0" in output


def test_the_published_tank_level_is_what_an_independent_recomputation_gives(
    start_controller: Callable[..., Proc], robot_side: RobotSide, session: zenoh.Session
) -> None:
    start_controller(*FAST_STATUS)
    tank = Tank(capacity_j=3.0, initial_j=1.0, floor_j=0.1)
    with_tank = preset("disturbance").model_copy(update={"tank": tank, "immediate": True})
    run = [robot_side.step(*trajectory(n)) for n in range(5)]  # the tank comes in mid-run
    thread, replies = in_background(
        lambda: query(session, keys.gains(ROBOT), Ack, with_tank, timeout=5)
    )
    while thread.is_alive() or len(run) < 10:
        run.append(robot_side.step(*trajectory(len(run))))
    ack = only(replies).value
    assert ack is not None and ack.applied_at_state_seq is not None
    for _ in range(1500):
        run.append(robot_side.step(*trajectory(len(run))))
    first = ack.applied_at_state_seq
    states = [s for s, _ in run if s.seq >= first]
    published = [robot_side.wait_adaptation(s.seq) for s in states]
    # From the published e, e_dot, K, D, u and the states' q_dot alone; the tank started at
    # initial_j on the first tick with it (the K and D before it: that tick's predecessor).
    before = robot_side.wait_adaptation(first - 1)
    level, k_prev, d_prev = tank.initial_j, before.stiffness, before.damping
    worst = 0.0
    for state, a in zip(states, published, strict=True):
        assert a.tank_level_j is not None and a.tank_inflow_j is not None
        t = a.period_s
        inflow = outflow = 0.0
        for j in range(7):
            inflow += d_prev[j] * a.error_rate[j] ** 2 * t
            delta_k = a.stiffness[j] - k_prev[j]
            if delta_k > 0:
                outflow += 0.5 * delta_k * a.error[j] ** 2
            else:
                inflow -= 0.5 * delta_k * a.error[j] ** 2
            power = a.feedforward[j] * state.velocity[j] * t
            outflow, inflow = (outflow + power, inflow) if power > 0 else (outflow, inflow - power)
        level = min(max(level + inflow - outflow, 0.0), tank.capacity_j)
        worst = max(worst, abs(a.tank_level_j - level) / max(level, 1e-12))
        k_prev, d_prev = a.stiffness, a.damping
    assert worst <= 1e-9, worst
    status = robot_side.wait_status(lambda s: s.tank_level_j is not None)
    assert status.tank_level_j is not None and 0.0 <= status.tank_level_j <= tank.capacity_j
    # A tank far too small: the arm held still 0.1 rad off q0 (no dissipation refills it)
    # while K climbs, so it reaches its floor: a status condition, counted.
    tiny = with_tank.model_copy(
        update={"tank": Tank(capacity_j=0.02, initial_j=0.02, floor_j=0.01)}
    )
    thread, replies = in_background(lambda: query(session, keys.gains(ROBOT), Ack, tiny))
    off = [q - 0.1 for q in NEUTRAL_POSE]
    while thread.is_alive() or len(run) < 1600:
        run.append(robot_side.step(off, [0.0] * 7))
    depleted = robot_side.wait_status(lambda s: s.tank_depleted, what="the tank at its floor")
    assert depleted.gains_revision == 2 and depleted.tank_depletions >= 1
    assert depleted.tank_level_j == pytest.approx(0.01, abs=1e-9)


def test_at_rate_hz_500_the_law_and_the_posture_walk_step_over_2_ms(
    start_controller: Callable[..., Proc], robot_side: RobotSide
) -> None:
    """The period comes from --rate-hz, not from 1 kHz: each state of a 500 Hz robot side moves
    q0 by POSTURE_RATE x 2 ms towards the sawing posture, and the law integrates over 2 ms."""
    start_controller("--rate-hz", "500", "--preset", "sawing")
    still = [0.0] * 7
    run = [robot_side.step(NEUTRAL_POSE, still) for _ in range(40)]
    walked = []
    for state, _command in run[-10:]:  # the adaptation stream is matched by then
        adaptation = robot_side.wait_adaptation(state.seq)
        assert adaptation.period_s == 0.002
        walked.append(adaptation.q_desired[3])
    steps = [abs(b - a) for a, b in zip(walked, walked[1:], strict=False)]
    assert steps == pytest.approx([POSTURE_RATE * 0.002] * len(steps), rel=1e-9)
