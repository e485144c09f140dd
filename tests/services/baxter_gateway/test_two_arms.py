"""One gateway serving both arms of one Baxter under two robot ids (``--robots``), over a real
rosmaster and the emulator's two-arm physics, seen from a real Zenoh router.

One stack for the module. Each test leaves the robot enabled and both arms idle.
"""

from __future__ import annotations

import itertools
import signal
import time
from collections.abc import Iterator

import pytest
from pydantic import ValidationError

from bioimp.runtime.bus import CONTROL, SAFETY, Publisher, query, subscribe
from schemas import keys
from schemas.description import RobotDescription
from schemas.messages import (
    Ack,
    AdaptationState,
    EStop,
    EStopReport,
    JointCommand,
    SafetyLimits,
)
from schemas.robot import NEUTRAL_POSE, joint_names
from services.baxter_gateway.settings import GatewaySettings
from tests.services.baxter_gateway.ros_stack import STARTUP_S, RosMaster, Stack, module_stack
from tests.support import Proc, wait_until

LEFT, RIGHT = "baxter-left", "baxter-right"
ROBOTS = (LEFT, RIGHT)
SIDE = {LEFT: "left", RIGHT: "right"}
TOLERANT = {"command_timeout_s": 0.1, "state_timeout_s": 0.2}
"""The timeouts of test_gateway.py, for a shared 2-core machine."""
PUSH = "0,0,-15"
"""N, world frame, on the right lower forearm for 2 s (SIGUSR1), as test_end_to_end.py's."""
HOLD_TOLERANCE = 0.02
"""rad: every joint's error while a controller holds its arm undisturbed (test_end_to_end)."""
STIFFENED_NM_RAD = 20.0
"""The pushed arm's rise in max stiffness that counts as stiffening (test_end_to_end's)."""
UNMOVED_NM_RAD = 5.0
"""The other arm's largest allowed rise meanwhile: a quarter of a stiffening."""
_revisions = itertools.count(1)


def set_limits(stack: Stack, robot: str, sides: int = 1, **fields: object) -> SafetyLimits:
    limits = SafetyLimits.model_validate({**TOLERANT, **fields, "revision": next(_revisions)})
    acks = query(stack.session, keys.limits(robot), Ack, payload=limits, timeout=5)
    assert len(acks) == sides and all(a.value and a.value.revision == limits.revision for a in acks)
    return limits


@pytest.fixture(scope="module")
def stack(
    ros_python: str, ros_master: RosMaster, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Stack]:
    with module_stack(
        ros_python,
        ros_master,
        tmp_path_factory.mktemp("two-arms"),
        emulator_args=(
            "--trace-torque",
            "--perturb-link",
            "right_lower_forearm",
            "--perturb-force",
            PUSH,
        ),  # fmt: skip
        gateway_args=("--robots", ",".join(ROBOTS)),
        robots=ROBOTS,
    ) as running:
        for robot in ROBOTS:
            set_limits(running, robot)
        yield running


def command(stack: Stack, robot: str, commands: Publisher[JointCommand], effort: list[float]):
    state = stack.watches[robot].state
    assert state is not None
    commands.put(
        JointCommand(
            seq=commands.next_seq(), stamp_ns=time.time_ns(), state_seq=state.seq, effort=effort
        )
    )


def estop_report(stack: Stack, robot: str) -> EStopReport:
    (reply,) = query(stack.session, keys.estop(robot), EStopReport, timeout=5)
    assert reply.value is not None
    return reply.value


def reset(stack: Stack, robot: str) -> None:
    release = EStop(seq=0, stamp_ns=time.time_ns(), engaged=False, reason="test reset")
    (ack,) = query(stack.session, keys.estop_reset(robot), Ack, payload=release, timeout=5)
    assert ack.value == Ack(side="robot")


def test_robots_names_both_limbs_and_replaces_robot_and_side() -> None:
    both = GatewaySettings(robots="baxter-right, baxter-left")
    assert both.limbs == (("right", RIGHT), ("left", LEFT))
    assert GatewaySettings(side="right", robot="mine").limbs == (("right", "mine"),)
    for refused in (
        {"robots": "baxter-left,panda"},
        {"robots": "baxter-left,baxter-left"},
        {"robots": "baxter-left,baxter-right", "side": "right"},
        {"robots": "baxter-left,baxter-right", "robot": "mine"},
    ):
        with pytest.raises(ValidationError):
            GatewaySettings.model_validate(refused)


def test_each_robot_id_is_its_own_arm_with_its_own_description(stack: Stack) -> None:
    ready = stack.events.wait("ready")
    assert ready["arms"] == ["left", "right"]
    for robot in ROBOTS:
        state = stack.watches[robot].state
        assert state is not None and state.name == list(joint_names(SIDE[robot]))
        assert state.position == pytest.approx(NEUTRAL_POSE, abs=5e-3)
        (reply,) = query(stack.session, keys.description(robot), RobotDescription, timeout=5)
        assert reply.value is not None
        assert reply.value.model == robot
        assert reply.value.joint_names == list(joint_names(SIDE[robot]))
        status = stack.watches[robot].next_status()
        assert (status.backend, status.mode, status.robot_enabled) == ("gateway", "safe", True)


def test_a_command_for_one_arm_reaches_only_its_limb(stack: Stack) -> None:
    mark = stack.events.count()
    commands = Publisher(stack.session, keys.joint_command(RIGHT), JointCommand, CONTROL)
    asked = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.05]

    def right_in_torque_mode() -> list[dict[str, object]]:
        command(stack, RIGHT, commands, asked)  # like a controller, until one is forwarded
        return stack.events.matching("mode", mark, side="right", mode="torque")

    try:
        entered = wait_until(right_in_torque_mode, 10, "the right arm in torque mode")[0]
    finally:
        commands.undeclare()
    assert entered["names"] == list(joint_names("right"))
    stack.events.wait("mode", after=mark, side="right", mode="position", reason="command_timeout")
    traced = stack.events.matching("torque_command", mark)
    assert traced and {e["side"] for e in traced} == {"right"}
    assert stack.events.matching("mode", mark, side="left") == []
    right = wait_until(
        lambda: (s := stack.watches[RIGHT].next_status()).mode == "safe" and s, 10, "right safe"
    )
    assert right.commands_forwarded and right.commands_forwarded >= 1
    assert not stack.watches[LEFT].next_status().commands_forwarded


def test_limits_are_each_arms_own(stack: Stack) -> None:
    mark = stack.events.count()
    set_limits(stack, RIGHT, command_timeout_s=0.15)
    stack.events.wait("command_timeout", after=mark, side="right", seconds=0.15)
    set_limits(stack, RIGHT)
    stack.events.wait("command_timeout", after=mark, side="right", seconds=0.1)
    assert stack.events.matching("command_timeout", mark, side="left") == []


def test_an_estop_on_one_arm_stops_baxter_and_it_is_reset_once_both_arms_are(
    stack: Stack,
) -> None:
    """Baxter's stop is the whole robot's: the other arm latches too, and resetting one arm
    leaves the robot stopped until the other is reset as well."""
    mark = stack.events.count()
    raised = len(stack.watches[RIGHT].estops)
    estops = Publisher(stack.session, keys.estop(LEFT), EStop, SAFETY)
    estops.put(EStop(seq=0, stamp_ns=time.time_ns(), engaged=True, reason="test", source="pytest"))
    estops.undeclare()
    stack.events.wait("super_stop", after=mark)
    right_estop = wait_until(
        lambda: stack.watches[RIGHT].estops[raised:], 10, "the right arm's EStop on Zenoh"
    )[0]
    assert (right_estop.engaged, right_estop.source) == (True, "gateway")
    assert right_estop.reason.endswith("after baxter-left's e-stop (test)"), right_estop.reason
    assert estop_report(stack, LEFT).source == "pytest"
    assert estop_report(stack, RIGHT).engaged

    reset(stack, LEFT)
    stack.gateway.wait_output("Baxter stays stopped while baxter-right is e-stopped", 10)
    assert not estop_report(stack, LEFT).engaged
    stack.watches[LEFT].next_status()
    still = stack.watches[LEFT].next_status()  # a full status period after the reset
    assert still.robot_enabled is False and stack.events.matching("super_reset", mark) == []

    reset(stack, RIGHT)
    stack.events.wait("super_reset", after=mark)
    stack.events.wait("enabled", after=mark)
    for robot in ROBOTS:
        wait_until(
            lambda r=robot: (
                (s := stack.watches[r].next_status()).robot_enabled and s.mode == "safe"
            ),
            10,
            f"{robot} enabled again",
        )
        assert not estop_report(stack, robot).engaged


def test_a_controller_per_arm_a_push_on_one_stiffens_only_that_arm(
    stack: Stack, tmp_path_factory: pytest.TempPathFactory
) -> None:
    """Two unchanged `bioimp controller`s, one per robot id, as against a real two-arm Baxter
    (`--clock internal`, the law at 1 kHz on the freshest 100 Hz state)."""
    log_dir = tmp_path_factory.mktemp("controllers")
    adaptation: dict[str, list[AdaptationState]] = {robot: [] for robot in ROBOTS}
    subscribers = [
        subscribe(
            stack.session,
            keys.adaptation(robot),
            AdaptationState,
            lambda m, _s, r=robot: adaptation[r].append(m),
            stack.watch.rejects,
        )
        for robot in ROBOTS
    ]
    controllers = [
        Proc(
            [
                "controller",
                "--connect",
                stack.router,
                "--robot",
                robot,
                "--clock",
                "internal",
                "--no-realtime",
            ],
            log_dir,
            f"controller-{robot}",
        )  # fmt: skip
        for robot in ROBOTS
    ]
    try:
        for controller in controllers:
            controller.wait_output("controller ready", timeout=STARTUP_S)
        for robot in ROBOTS:
            set_limits(stack, robot, sides=2)

        def held(robot: str) -> bool:
            window = adaptation[robot][-200:]
            return len(window) == 200 and all(
                abs(e) < HOLD_TOLERANCE for a in window for e in a.error
            )

        for robot in ROBOTS:
            wait_until(lambda r=robot: held(r), 30, f"{robot} held at q0 under its controller")
        k_before = {robot: max(adaptation[robot][-1].stiffness) for robot in ROBOTS}

        mark = stack.events.count()
        left_from = len(adaptation[LEFT])
        stack.emulator.signal(signal.SIGUSR1)
        stack.events.wait("perturbation", after=mark, active=True)
        wait_until(
            lambda: max(adaptation[RIGHT][-1].stiffness) > k_before[RIGHT] + STIFFENED_NM_RAD,
            10,
            "the pushed right arm to stiffen",
        )
        stack.events.wait("perturbation", after=mark, active=False)
        left_during = adaptation[LEFT][left_from:]
        assert left_during, "no left adaptation during the push"
        assert max(max(a.stiffness) for a in left_during) <= k_before[LEFT] + UNMOVED_NM_RAD
        wait_until(lambda: held(RIGHT), 15, "the right arm back at q0 after the push")
    finally:
        for controller in controllers:
            controller.stop()
        for subscriber in subscribers:
            subscriber.undeclare()
    for robot in ROBOTS:
        wait_until(
            lambda r=robot: stack.watches[r].next_status().mode == "safe", 10, f"{robot} safe"
        )
