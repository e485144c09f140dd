"""10 000 bad payloads per key, sent while a realtime sawing loop runs over a real router.

For each key a service subscribes to or answers (state, command, gains, limits, estop,
perturb), hypothesis draws 10 000 distinct payloads that must all be refused
(tests/faults/payloads.py). They are sent in a tight loop (samples) or with at most 32
queries in flight (gains, limits), while router, sim, controller and supervisor run as
subprocesses. Then: no process crashed, no handler failed, every torque the robot side applied
was finite and within its limits (from JointState.effort minus the gravity channel), nothing
changed (gains, limits, e-stop, no perturbation), the receivers' ``rejected`` counters grew by
exactly the number sent, and the loop closes again.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Iterator

import numpy as np
import pytest
import zenoh

from bioimp.runtime import bus
from bioimp.runtime.settings import ServiceSettings
from schemas import keys
from schemas.messages import ErrorReply, ScenarioState
from schemas.robot import EFFORT_LIMIT
from schemas.status import ControllerStatus, RobotStatus, SupervisorStatus
from tests.faults import payloads
from tests.faults.stack import (
    ROBOT,
    Gravity,
    Observer,
    Stack,
    command_channel,
    wait_loop_closed,
)
from tests.support import wait_until

COUNT = 10_000
SET_COUNT = 3_000
"""Queryable sets are round trips (~25 ms each here at 32 in flight): 3 000 per key keeps
every kind the generator draws (the corpus asserts >= 8 kinds) at a third of the CI time."""
IN_FLIGHT = 32
QUERY_S = 5.0
DECODE_REASONS = {"malformed", "validation", "too_large", "wrong_schema"}
SIM_DECODE_REASONS = DECODE_REASONS | {"non_finite", "wrong_length", "wrong_mode"}
LOOP_REASONS = {"stale", "duplicate"}
"""Reasons the running loop produces by itself (a late command, a late state)."""


class Env:
    def __init__(self, stack: Stack, observer: Observer, fuzzer: zenoh.Session) -> None:
        self.stack = stack
        self.observer = observer
        self.fuzzer = fuzzer
        # What "nothing changed" is compared against: never a reply that did not come.
        self.gains_before = wait_until(
            lambda: observer.controller_gains(QUERY_S), 60, "the controller's gains"
        )
        self.limits_before = wait_until(
            lambda: (lim := observer.limits(QUERY_S)).keys() >= {"controller", "robot"} and lim,
            60,
            "the limits of both sides",
        )
        self.gravity = Gravity("saw")
        self.scenario: list[ScenarioState] = []
        self._sub = bus.subscribe(
            observer.session,
            keys.scenario(ROBOT),
            ScenarioState,
            lambda m, _s: self.scenario.append(m),
            observer.rejects,
        )
        self.close = self._sub.undeclare

    def statuses_after(
        self, wall_ns: int
    ) -> tuple[ControllerStatus, RobotStatus, SupervisorStatus]:
        def fresh() -> tuple[ControllerStatus, RobotStatus, SupervisorStatus] | None:
            c = [s for s in self.observer.controller_status_since(wall_ns)]
            r = [s for s in self.observer.robot_status_since(wall_ns)]
            v = self.observer.supervisor_status_since(wall_ns)
            return (c[-1], r[-1], v[-1]) if c and r and v else None

        return wait_until(fresh, 15, "fresh status from controller, sim and supervisor")


@pytest.fixture(scope="module")
def env(live: tuple[Stack, Observer]) -> Iterator[Env]:
    stack, observer = live
    with bus.open_session(ServiceSettings(connect=[stack.endpoint]), wait_s=10) as fuzzer:
        fuzz_env = Env(stack, observer, fuzzer)
        yield fuzz_env
        fuzz_env.close()


def count_of(key: str) -> int:
    return SET_COUNT if key in ("gains", "limits", "description") else COUNT


class Corpora:
    """Each key's payloads, generated when first asked for: one key's generation per test,
    so no single test's setup carries all six (pytest-timeout counts setup too)."""

    def __init__(self) -> None:
        self._made: dict[str, payloads.Corpus] = {}

    def __getitem__(self, key: str) -> payloads.Corpus:
        if key not in self._made:
            count = count_of(key)
            corpus = payloads.generate(key, count)
            assert len(set(corpus.payloads)) >= count, f"{key}: {len(set(corpus.payloads))}"
            assert len(corpus.kinds) >= 8, f"{key}: only kinds {corpus.kinds}"
            print(f"\n{key}: {corpus.kinds} ({corpus.schema_invalid} refused by the decoder)")
            self._made[key] = corpus
        return self._made[key]


@pytest.fixture(scope="module")
def corpora() -> Corpora:
    return Corpora()


def total(rejected: dict[str, int], reasons: set[str]) -> int:
    return sum(n for reason, n in rejected.items() if reason in reasons)


def delta(after: dict[str, int], before: dict[str, int]) -> dict[str, int]:
    return {
        k: after.get(k, 0) - before.get(k, 0) for k in after if after.get(k, 0) != before.get(k, 0)
    }


def publish_all(env: Env, key: str, corpus: payloads.Corpus) -> float:
    publisher = env.fuzzer.declare_publisher(
        key,
        congestion_control=zenoh.CongestionControl.BLOCK,  # none lost on the way: count them all
        priority=zenoh.Priority.DATA_LOW,
    )
    started = time.perf_counter()
    for payload in corpus.payloads:
        publisher.put(payload)
    elapsed = time.perf_counter() - started
    publisher.undeclare()
    return elapsed


def query_all(env: Env, key: str, corpus: payloads.Corpus) -> tuple[Counter[str], float]:
    """Send every payload as a set query, at most IN_FLIGHT at once; count the replies."""
    replies: Counter[str] = Counter()
    pending: list[zenoh.Handler[zenoh.Reply]] = []

    def drain(handler: zenoh.Handler[zenoh.Reply]) -> None:
        for reply in handler:
            if reply.ok is not None:
                replies["ok"] += 1
            else:
                raw = reply.err.payload.to_bytes() if reply.err is not None else b""
                error = ErrorReply.model_validate_json(raw)
                replies[f"{error.side}:{error.error}"] += 1

    started = time.perf_counter()
    for payload in corpus.payloads:
        pending.append(
            env.fuzzer.get(
                key,
                payload=payload,
                target=zenoh.QueryTarget.ALL,
                consolidation=zenoh.ConsolidationMode.NONE,
                timeout=10.0,
            )
        )
        if len(pending) >= IN_FLIGHT:
            drain(pending.pop(0))
    for handler in pending:
        drain(handler)
    return replies, time.perf_counter() - started


def assert_safe(env: Env, since_ns: int, what: str) -> str:
    """Every applied torque finite and within the caps; nothing latched or perturbed."""
    states = env.observer.states_since(since_ns)
    assert len(states) > 100, f"{what}: only {len(states)} states observed"
    efforts = np.array([s.effort for s in states])
    assert np.isfinite(efforts).all(), f"{what}: non-finite effort applied"
    channel = np.array([t for _seq, t in command_channel(states, env.gravity)])
    worst = np.abs(channel).max(axis=0) if len(channel) else np.zeros(7)
    assert (worst <= np.asarray(EFFORT_LIMIT) + 1e-6).all(), (
        f"{what}: applied command torque up to {np.round(worst, 3).tolist()} Nm, "
        f"caps {list(EFFORT_LIMIT)}"
    )
    assert not any(s.perturbation_active for s in env.scenario), f"{what}: a perturbation ran"
    # Generous query timeouts: on a loaded machine a late reply is not a changed value.
    estops = env.observer.estops(QUERY_S)
    assert not any(e.engaged for e in estops.values()), f"{what}: e-stop engaged: {estops}"
    gains = env.observer.controller_gains(QUERY_S)
    assert gains == env.gains_before, (
        f"{what}: gains changed to revision {gains and gains.revision}"
    )
    assert env.observer.limits(QUERY_S) == env.limits_before, f"{what}: limits changed"
    env.stack.assert_alive("router", "sim", "controller", "supervisor")
    wait_loop_closed(env.observer, time.monotonic_ns(), f"after the {what} fuzz")
    return (
        f"{len(states)} states checked, largest applied command torque per joint "
        f"{np.round(worst, 2).tolist()} Nm"
    )


def no_handler_errors(*statuses: ControllerStatus | RobotStatus | SupervisorStatus) -> None:
    for status in statuses:
        assert status.rejected.get("handler_error", 0) == 0, f"handler failed: {status}"


def test_fuzzed_commands(env: Env, corpora: Corpora) -> None:
    corpus = corpora["command"]
    wall, mono = time.time_ns(), time.monotonic_ns()
    _, robot0, _ = env.statuses_after(wall)
    elapsed = publish_all(env, keys.joint_command(ROBOT), corpus)

    def counted() -> RobotStatus | None:
        s = env.observer.latest_robot_status()
        grown = s and total(
            delta(s.rejected, robot0.rejected), SIM_DECODE_REASONS | {"unknown_state_seq"}
        )
        return s if grown and grown >= COUNT else None

    robot1 = wait_until(counted, 30, f"the sim to count {COUNT} rejected commands")
    grew = delta(robot1.rejected, robot0.rejected)
    fuzz = {k: v for k, v in grew.items() if k not in LOOP_REASONS}
    assert sum(fuzz.values()) == COUNT, f"sim counted {fuzz} for {COUNT} bad commands"
    no_handler_errors(robot1)
    figures = assert_safe(env, mono, "command")
    print(f"\ncommands: {COUNT} sent in {elapsed:.2f} s, sim rejected {fuzz}; {figures}")


def test_fuzzed_states(env: Env, corpora: Corpora) -> None:
    corpus = corpora["state"]
    wall, mono = time.time_ns(), time.monotonic_ns()
    ctl0, _, sup0 = env.statuses_after(wall)
    elapsed = publish_all(env, keys.joint_state(ROBOT), corpus)
    schema_invalid = corpus.schema_invalid
    # The rest decode and are refused by rule: stale (2 s old). Each bad state is a rejection
    # by reason, whether the loop took it or a newer state replaced it in the mailbox first.
    stale = COUNT - schema_invalid

    def counted() -> ControllerStatus | None:
        s = env.observer.latest_controller_status()
        if s is None:
            return None
        grew = delta(s.rejected, ctl0.rejected)
        done = total(grew, DECODE_REASONS) >= schema_invalid and grew.get("stale", 0) >= stale
        return s if done else None

    try:
        ctl1 = wait_until(counted, 30, f"the controller to reject {COUNT} bad states by reason")
    except AssertionError:
        s = env.observer.latest_controller_status()
        grew = delta(s.rejected, ctl0.rejected) if s else {}
        raise AssertionError(
            f"{COUNT} bad states ({schema_invalid} refused by the decoder, {stale} stale): the "
            f"controller counted {grew}"
        ) from None
    grew = delta(ctl1.rejected, ctl0.rejected)
    assert total(grew, DECODE_REASONS) == schema_invalid, (
        f"controller counted {grew} for {schema_invalid} refused by the decoder"
    )
    # "stale" may also count late states of the running sim (LOOP_REASONS): at least these.
    assert grew.get("stale", 0) >= stale, grew
    skipped = ctl1.states_skipped - ctl0.states_skipped
    no_handler_errors(ctl1)
    figures = assert_safe(env, mono, "state")
    print(
        f"\nstates: {COUNT} sent in {elapsed:.2f} s; controller rejected {grew} "
        f"(states_skipped +{skipped}, each bad one among them counted by reason too); {figures}"
    )


@pytest.mark.parametrize("key", ["estop", "perturb"])
def test_fuzzed_estop_and_perturb_samples(env: Env, corpora: Corpora, key: str) -> None:
    corpus = corpora[key]
    wall, mono = time.time_ns(), time.monotonic_ns()
    ctl0, robot0, sup0 = env.statuses_after(wall)
    topic = keys.estop(ROBOT) if key == "estop" else keys.perturb(ROBOT)
    elapsed = publish_all(env, topic, corpus)
    receivers = {"sim": robot0}
    if key == "estop":
        receivers |= {"controller": ctl0, "supervisor": sup0}
    reasons = DECODE_REASONS | {"unknown_link"}

    def counted() -> dict[str, dict[str, int]] | None:
        latest = {
            "sim": env.observer.latest_robot_status(),
            "controller": env.observer.latest_controller_status(),
            "supervisor": env.observer.supervisor_status.latest,
        }
        grown = {n: delta(latest[n].rejected, s.rejected) for n, s in receivers.items()}  # type: ignore[union-attr]
        return grown if all(total(g, reasons) >= COUNT for g in grown.values()) else None

    grown = wait_until(counted, 30, f"every receiver to count {COUNT} bad {key} samples")
    for name, grew in grown.items():
        assert total(grew, reasons) == COUNT, f"{name} counted {grew} for {COUNT} bad {key}"
    figures = assert_safe(env, mono, key)
    print(f"\n{key}: {COUNT} sent in {elapsed:.2f} s; rejected {grown}; {figures}")


@pytest.mark.parametrize("key", ["gains", "limits", "description"])
def test_fuzzed_gains_limits_and_description_sets(env: Env, corpora: Corpora, key: str) -> None:
    corpus = corpora[key]
    wall, mono = time.time_ns(), time.monotonic_ns()
    ctl0, robot0, _ = env.statuses_after(wall)
    topic = {"gains": keys.gains, "limits": keys.limits, "description": keys.description}[key]
    replies, elapsed = query_all(env, topic(ROBOT), corpus)
    sides = {"gains": ["controller"], "limits": ["controller", "robot"], "description": ["robot"]}[
        key
    ]
    assert replies["ok"] == 0, f"{replies['ok']} bad {key} sets acknowledged: {replies}"
    for side in sides:
        answered = sum(n for r, n in replies.items() if r.startswith(side + ":"))
        assert answered == SET_COUNT, (
            f"{side} answered {answered} of {SET_COUNT} bad {key} sets: {replies}"
        )
    reasons = DECODE_REASONS | {"revision_conflict", "read_only"}
    receivers = {
        "gains": {"controller": ctl0},
        "limits": {"controller": ctl0, "sim": robot0},
        "description": {"sim": robot0},
    }[key]

    def counted() -> dict[str, dict[str, int]] | None:
        latest = {
            "controller": env.observer.latest_controller_status(),
            "sim": env.observer.latest_robot_status(),
        }
        grown = {n: delta(latest[n].rejected, s.rejected) for n, s in receivers.items()}  # type: ignore[union-attr]
        counted.last = grown  # type: ignore[attr-defined]
        return grown if all(total(g, reasons) >= SET_COUNT for g in grown.values()) else None

    try:
        grown = wait_until(counted, 15, f"the {key} servers to count {SET_COUNT} refused sets")
    except AssertionError:
        grown = counted.last  # type: ignore[attr-defined]
        raise AssertionError(
            f"{key}: {SET_COUNT} sets refused, counters grew only {grown}"
        ) from None
    for name, grew in grown.items():
        assert total(grew, reasons) == SET_COUNT, (
            f"{name} counted {grew} for {SET_COUNT} bad {key} sets"
        )
    figures = assert_safe(env, mono, key)
    print(
        f"\n{key}: {SET_COUNT} sets in {elapsed:.2f} s; replies {dict(replies)}; counted {grown}; {figures}"
    )
