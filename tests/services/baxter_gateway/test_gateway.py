"""The gateway between a real rosmaster + the Baxter emulator and a real Zenoh router.

One stack for the module (starting it is the slow part). No test depends on another having
run: each leaves the robot enabled and idle, and the gateway the stack started is running at
the start of every test (``module_gateway`` starts it again after a test that stopped it).
"""

from __future__ import annotations

import contextlib
import itertools
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from bioimp.runtime.bus import (
    CONTROL,
    SAFETY,
    Publisher,
    QueryReply,
    RejectCounter,
    alive,
    query,
    serve,
    subscribe,
)
from schemas import keys
from schemas.messages import (
    Ack,
    EStop,
    EStopReport,
    JointCommand,
    LimitsReport,
    SafetyLimits,
)
from schemas.robot import joint_names
from schemas.status import RobotStatus
from tests.services.baxter_gateway.ros_stack import STARTUP_S, RosMaster, Stack, module_stack
from tests.support import Proc, wait_until

ROBOT = "baxter-left"
LEFT = list(joint_names("left"))
START_POSE = (0.1, -0.5, 0.2, 0.9, -0.3, 1.0, 0.4)
"""Every joint different, so a joint mapped by index instead of by name shows."""
TOLERANT = {"command_timeout_s": 0.1, "state_timeout_s": 0.2}
"""Timeouts for a shared 2-core test machine, where a Python process can stall for tens of ms
(the defaults, 20 ms and 50 ms, are for a robot's dedicated host). Set over the limits
queryable, as an operator would; the e-stop and rejection paths do not depend on them."""
_revisions = itertools.count(1)


def set_limits(stack: Stack, **fields: object) -> SafetyLimits:
    limits = SafetyLimits.model_validate({**TOLERANT, **fields, "revision": next(_revisions)})
    (ack,) = query(stack.session, keys.limits(ROBOT), Ack, payload=limits, timeout=5)
    assert ack.value is not None
    assert (ack.value.side, ack.value.revision) == ("robot", limits.revision)
    return limits


@pytest.fixture(scope="module")
def stack(
    ros_python: str, ros_master: RosMaster, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Stack]:
    with module_stack(
        ros_python,
        ros_master,
        tmp_path_factory.mktemp("gateway"),
        emulator_args=("--start-pose", ",".join(map(str, START_POSE)), "--trace-torque"),
    ) as running:
        set_limits(running)
        yield running


@pytest.fixture(autouse=True)
def module_gateway(stack: Stack, ros_python: str, tmp_path: Path) -> Proc:
    """The stack's gateway, running: started again (default options) if a test stopped it."""
    if not stack.gateway.alive():
        stack.gateway.stop()
        started_ns = time.time_ns()
        gateway = Proc(
            ["gateway", "--connect", stack.router], tmp_path, "gateway", stack.master.env,
            ros_python,
        )  # fmt: skip
        stack.gateway = gateway
        wait_until(
            lambda: (
                (s := stack.watch.status) is not None
                and s.stamp_ns > started_ns
                and s.robot_enabled
                and s.ros_connected
                or not gateway.alive()
            ),
            STARTUP_S,
            "the gateway started again to report Baxter enabled",
        )
        assert gateway.alive(), gateway.output[-3000:]
        set_limits(stack)
    return stack.gateway


def command_for_newest_state(
    stack: Stack, commands: Publisher[JointCommand], effort: list[float]
) -> None:
    state = stack.watch.state
    assert state is not None
    commands.put(
        JointCommand(
            seq=commands.next_seq(), stamp_ns=time.time_ns(), state_seq=state.seq, effort=effort
        )
    )


def test_joint_state_is_the_arm_by_name_in_s0_w2_order(stack: Stack) -> None:
    state = stack.first_state  # the emulator's start pose, whatever the tests did since
    assert state is not None
    assert state.name == LEFT
    assert state.position == pytest.approx(START_POSE, abs=2e-3)
    assert state.velocity == pytest.approx([0.0] * 7, abs=0.05)
    ready = stack.events.wait("ready")
    assert len(ready["names"]) == 17 and ready["names"] == sorted(ready["names"])
    status = stack.watch.next_status()
    assert (status.backend, status.clock, status.mode) == ("gateway", "robot", "safe")
    assert status.robot_enabled and status.ros_connected and not status.estop_engaged
    assert alive(stack.session, keys.health(ROBOT, "robot")) == [keys.health(ROBOT, "robot")]


def test_command_reaches_the_emulator_as_torque_mode_saturated(stack: Stack) -> None:
    # Small caps keep the arm slow (joint damping 0.7 Nm s/rad, gravity compensated) while
    # the test repeats the command until the gateway forwards one.
    caps = [1.0, 1.0, 1.0, 1.0, 0.1, 0.1, 0.1]
    set_limits(stack, effort_max=caps)
    mark = stack.events.count()
    commands = Publisher(stack.session, keys.joint_command(ROBOT), JointCommand, CONTROL)
    asked = [3.0, -3.0, 0.5, -0.5, 0.3, -0.3, 0.05]

    def torque_mode_seen() -> list[dict[str, object]]:
        # Like a controller: answer the newest state until the gateway forwards one.
        command_for_newest_state(stack, commands, asked)
        return stack.events.matching("mode", mark, mode="torque")

    try:
        entered = wait_until(torque_mode_seen, 10, "the emulator to enter torque mode")[0]
    finally:
        commands.undeclare()
        set_limits(stack)

    assert entered["command_mode"] == 3  # TORQUE_MODE
    assert entered["names"] == LEFT
    assert entered["command"] == [1.0, -1.0, 0.5, -0.5, 0.1, -0.1, 0.05]
    # The commands stopped: Baxter's own timeout puts it back in position hold.
    stack.events.wait("mode", after=mark, mode="position", reason="command_timeout")
    status = wait_until(
        lambda: (s := stack.watch.next_status()).mode == "safe" and s, 10, "gateway safe mode"
    )
    assert status.commands_forwarded and status.commands_forwarded >= 1
    assert status.limit_ticks.get("effort", 0) >= 1


def test_a_torque_step_reaches_the_emulator_no_faster_than_effort_rate_max(stack: Stack) -> None:
    """A step from rest to 8 Nm is forwarded as a ramp: the first torque is what the rate
    allows over one state period (1 / state_rate_hint_hz = 10 ms), and every later one at most
    the rate x the time since the first (plus 20 ms for the two processes' scheduling)."""
    rate_nm_s = 20.0
    set_limits(stack, effort_rate_max=[rate_nm_s] * 7)
    wait_until(lambda: stack.watch.next_status().mode == "safe", 10, "the gateway not commanding")
    mark = stack.events.count()
    commands = Publisher(stack.session, keys.joint_command(ROBOT), JointCommand, CONTROL)
    step = [8.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]

    def ramped() -> list[dict[str, object]]:
        command_for_newest_state(stack, commands, step)
        seen = stack.events.matching("torque_command", mark)
        return seen if seen and seen[-1]["torque"][0] >= 2.0 else []  # type: ignore[index]

    try:
        seen = wait_until(ramped, 10, "the forwarded S0 torque to ramp to 2 Nm")
    finally:
        commands.undeclare()
        set_limits(stack)
    first_ns, first = seen[0]["t_ns"], seen[0]["torque"]
    assert first[0] == pytest.approx(rate_nm_s * 0.01, abs=1e-9)  # type: ignore[index]
    for event in seen:
        since_s = (event["t_ns"] - first_ns) / 1e9  # type: ignore[operator]
        assert event["torque"][0] <= first[0] + rate_nm_s * (since_s + 0.02)  # type: ignore[index]
        assert event["torque"][1:] == [0.0] * 6  # type: ignore[index]
    assert len(seen) >= 10  # a ramp, not one step
    assert stack.watch.next_status().limit_ticks.get("rate", 0) >= 1


def test_bad_commands_are_counted_and_never_reach_the_robot(stack: Stack) -> None:
    mark = stack.events.count()
    before = stack.watch.next_status()
    forwarded = before.commands_forwarded
    # Blocking congestion control: these must all arrive (CONTROL may drop under load).
    commands = Publisher(stack.session, keys.joint_command(ROBOT), JointCommand, SAFETY)
    state = stack.watch.state
    assert state is not None
    good = JointCommand(seq=0, stamp_ns=time.time_ns(), state_seq=state.seq, effort=[1.0] * 7)
    body = good.model_dump_json()
    commands.put_raw(b"{not json")
    commands.put_raw(body.replace("[1.0,1.0,1.0,1.0,1.0,1.0,1.0]", "[1.0,NaN,1,1,1,1,1]").encode())
    commands.put_raw(body.replace("[1.0,1.0,1.0,1.0,1.0,1.0,1.0]", "[1,1,1,1,1,1]").encode())
    commands.put_raw(body.replace('"effort"', '"volts":3,"effort"').encode())
    commands.put(good.model_copy(update={"state_seq": state.seq + 1_000_000}))
    commands.undeclare()

    expected = {"malformed": 1, "validation": 2, "wrong_length": 1, "unknown_state": 1}
    new: dict[str, int] = {}

    def counted() -> bool:
        rejected = stack.watch.next_status().rejected
        new.update({k: v - before.rejected.get(k, 0) for k, v in rejected.items()})
        return all(new.get(k, 0) >= n for k, n in expected.items())

    try:
        wait_until(counted, 10, f"the gateway to count {expected}")
    except AssertionError as exc:
        raise AssertionError(f"{exc}; counted {new}") from None
    assert stack.watch.status is not None and stack.watch.status.commands_forwarded == forwarded
    assert stack.events.matching("mode", mark, mode="torque") == []


def test_limits_queryable_is_the_robot_side_and_sets_baxter_timeout(stack: Stack) -> None:
    mark = stack.events.count()
    (reply,) = query(stack.session, keys.limits(ROBOT), LimitsReport, timeout=5)
    assert reply.value is not None and reply.value.side == "robot"
    in_force = reply.value.limits
    assert in_force == SafetyLimits(**TOLERANT, revision=in_force.revision)

    proposed = set_limits(stack, command_timeout_s=0.05)
    assert stack.events.wait("command_timeout", after=mark, seconds=0.05)
    (reply,) = query(stack.session, keys.limits(ROBOT), LimitsReport, timeout=5)
    assert reply.value is not None and reply.value.limits == proposed

    set_limits(stack)
    stack.events.wait("command_timeout", after=mark, seconds=TOLERANT["command_timeout_s"])


def estop_report(stack: Stack) -> EStopReport:
    (reply,) = query(stack.session, keys.estop(ROBOT), EStopReport, timeout=5)
    assert reply.value is not None
    return reply.value


def reset(stack: Stack) -> list[QueryReply[Ack]]:
    release = EStop(seq=0, stamp_ns=time.time_ns(), engaged=False, reason="test reset")
    return query(stack.session, keys.estop_reset(ROBOT), Ack, payload=release, timeout=5)


def reset_and_wait_enabled(stack: Stack, mark: int) -> None:
    (ack,) = reset(stack)
    assert ack.value == Ack(side="robot")
    stack.events.wait("super_reset", after=mark)
    stack.events.wait("enabled", after=mark)
    wait_until(
        lambda: (s := stack.watch.next_status()).robot_enabled and s.mode == "safe",
        10,
        "the gateway to see Baxter enabled again",
    )


def test_estop_over_zenoh_reaches_set_super_stop_and_reset_reenables(stack: Stack) -> None:
    mark = stack.events.count()
    estops = Publisher(stack.session, keys.estop(ROBOT), EStop, SAFETY)
    estops.put(
        EStop(
            seq=estops.next_seq(),
            stamp_ns=time.time_ns(),
            engaged=True,
            reason="test",
            source="pytest",
        )
    )
    stack.events.wait("super_stop", after=mark)
    report = estop_report(stack)
    assert (report.side, report.engaged, report.reason, report.source) == (
        "robot",
        True,
        "test",
        "pytest",
    )
    status = wait_until(
        lambda: (s := stack.watch.next_status()).mode == "estop" and s, 10, "estop mode"
    )
    assert status.estop_engaged and status.robot_enabled is False

    before = status.rejected.get("estop_latched", 0)
    commands = Publisher(stack.session, keys.joint_command(ROBOT), JointCommand, CONTROL)
    command_for_newest_state(stack, commands, [1.0] * 7)
    commands.undeclare()
    wait_until(
        lambda: stack.watch.next_status().rejected.get("estop_latched", 0) > before,
        10,
        "the command refused while latched",
    )
    estops.undeclare()

    reset_and_wait_enabled(stack, mark)
    assert not estop_report(stack).engaged
    assert stack.events.matching("mode", mark, mode="torque") == []


def test_estop_button_on_the_robot_is_raised_on_zenoh(stack: Stack) -> None:
    mark = stack.events.count()
    seen = len(stack.watch.estops)
    stack.emulator.signal(signal.SIGUSR2)  # press the emulated red button
    stack.events.wait("estop_button_pressed", after=mark)
    raised = wait_until(
        lambda: [e for e in stack.watch.estops[seen:] if e.engaged], 10, "an EStop on Zenoh"
    )[0]
    assert raised.source == "gateway" and "button pressed" in raised.reason
    assert estop_report(stack).engaged

    (refused,) = reset(stack)
    assert refused.error is not None and refused.error.error == "refused"

    stack.emulator.signal(signal.SIGUSR2)  # twist it out
    stack.events.wait("estop_button_released", after=mark)
    # Accepted once the released button has reached the gateway with /robot/state.
    wait_until(lambda: reset(stack)[0].value, 10, "a reset accepted after the release")
    stack.events.wait("super_reset", after=mark)
    stack.events.wait("enabled", after=mark)


@contextlib.contextmanager
def commanding(stack: Stack, effort: list[float]) -> Iterator[None]:
    """Answer the newest state with ``effort`` every 5 ms, like a (slow) controller."""
    commands = Publisher(stack.session, keys.joint_command(ROBOT), JointCommand, CONTROL)
    stop = threading.Event()

    def loop() -> None:
        while not stop.wait(0.005):
            command_for_newest_state(stack, commands, effort)

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    try:
        yield
    except AssertionError as exc:
        raise AssertionError(f"{exc}\nlast gateway status: {stack.watch.status}") from None
    finally:
        stop.set()
        thread.join()
        commands.undeclare()


def test_shutdown_leaves_torque_mode_and_holds_the_angles(stack: Stack, tmp_path: Path) -> None:
    mark = stack.events.count()
    with commanding(stack, [0.0] * 7):
        stack.events.wait("mode", after=mark, mode="torque")
        stack.events.wait("cuff_interaction", after=mark, suppressed=True)
        stack.gateway.signal(signal.SIGTERM)
        assert stack.gateway.popen.wait(10) == 0
    stack.events.wait("command_timeout", after=mark, seconds=0.2)
    held = [
        e
        for e in stack.events.all()[mark:]
        if e["event"] in ("mode", "position_command") and e.get("command_mode") == 1
    ]
    assert held, "no POSITION_MODE hold command from the gateway on exit"
    assert held[-1]["names"] == LEFT
    assert stack.watch.state is not None
    # The angles of the gateway's last robot state (the arm floats slowly under zero torque).
    assert held[-1]["command"] == pytest.approx(stack.watch.state.position, abs=0.05)
    assert alive(stack.session, keys.health(ROBOT, "robot")) == []


def test_gateway_asked_to_suppresses_gravity_compensation_only_while_commanding(
    stack: Stack, ros_python: str, tmp_path: Path
) -> None:
    """A gateway of its own, started with --suppress-gravity-compensation, in place of the
    stack's (two robot sides on one robot would fight)."""
    stack.gateway.signal(signal.SIGTERM)
    assert stack.gateway.popen.wait(10) == 0
    wait_until(lambda: alive(stack.session, keys.health(ROBOT, "robot")) == [], 10, "no robot side")
    gateway = Proc(
        ["gateway", "--connect", stack.router, "--suppress-gravity-compensation"],
        tmp_path, "gateway-suppress", stack.master.env, ros_python,
    )  # fmt: skip
    try:
        wait_until(
            lambda: alive(stack.session, keys.health(ROBOT, "robot")) or not gateway.alive(),
            STARTUP_S,
            "the second gateway",
        )
        set_limits(stack)  # a new gateway starts from the default limits
        mark = stack.events.count()
        with commanding(stack, [0.0] * 7):
            stack.events.wait("mode", after=mark, mode="torque")
            stack.events.wait("gravity_compensation", after=mark, on=False)
            wait_until(
                lambda: stack.watch.next_status().gravity_compensation is False,
                10,
                "status to report gravity compensation off",
            )
        stack.events.wait("mode", after=mark, mode="position", reason="command_timeout")
        # No more commands: the gateway stops suppressing and Baxter's compensation returns.
        stack.events.wait("gravity_compensation", after=mark, on=True)
    finally:
        gateway.stop()


def test_a_gateway_started_under_an_engaged_estop_starts_latched_and_stops_baxter(
    stack: Stack, ros_python: str, tmp_path: Path
) -> None:
    """A gateway of its own, started while an operator's e-stop is latched (served here as the
    supervisor serves its latch) next to an enabled Baxter, in place of the stack's (two robot
    sides on one robot would fight, and its status would be taken for the new one's)."""
    stack.gateway.signal(signal.SIGTERM)
    assert stack.gateway.popen.wait(10) == 0
    wait_until(lambda: alive(stack.session, keys.health(ROBOT, "robot")) == [], 10, "no robot side")
    stop_operator = serve(
        stack.session,
        keys.estop(ROBOT),
        EStop,
        lambda: EStopReport(side="supervisor", engaged=True, reason="maintenance"),
        lambda _estop: Ack(side="supervisor"),
        RejectCounter("operator"),
        "supervisor",
    )
    statuses: list[RobotStatus] = []
    watch = subscribe(
        stack.session,
        keys.status(ROBOT, "robot"),
        RobotStatus,
        lambda status, _s: statuses.append(status),
        RejectCounter("test"),
    )
    mark = stack.events.count()
    gateway = Proc(
        ["gateway", "--connect", stack.router], tmp_path, "gateway-latched", stack.master.env,
        ros_python,
    )  # fmt: skip
    try:
        first = wait_until(lambda: statuses and statuses[0], STARTUP_S, "a first gateway status")
        assert first.estop_engaged and first.mode == "estop", first
        stack.events.wait("super_stop", after=mark, timeout=STARTUP_S)
        replies = query(stack.session, keys.estop(ROBOT), EStopReport, timeout=5)
        (report,) = [r.value for r in replies if r.value is not None and r.value.side == "robot"]
        assert report.engaged and report.reason == "latched at startup (supervisor): maintenance"
        wait_until(lambda: stack.watch.next_status().robot_enabled is False, 10, "Baxter stopped")
        assert stack.events.matching("enabled", mark) == []
        # Released like any e-stop (on estop/reset, which only the robot side serves here):
        # Baxter is reset, then enabled.
        assert {r.value.side for r in reset(stack) if r.value is not None} == {"robot"}
        stack.events.wait("super_reset", after=mark)
        stack.events.wait("enabled", after=mark)
    finally:
        watch.undeclare()
        stop_operator()
        gateway.stop()
