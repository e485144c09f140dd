"""The controller checks the robot's description (a fake robot side speaking the real protocol:
``bioimp/{robot}/description`` served with bioimp.runtime.bus, states published, commands read)."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest
import zenoh

from bioimp.arm.models import model
from bioimp.runtime import bus
from schemas import keys
from schemas.description import RobotDescription
from schemas.messages import ErrorReply
from schemas.robot import NEUTRAL_POSE
from schemas.status import ControllerStatus
from tests.services.controller.conftest import ROBOT, RobotSide
from tests.support import Proc, wait_until

ZERO = [0.0] * 7


class Described:
    """Serves ``description`` on the robot's key; the test may swap it."""

    def __init__(self, session: zenoh.Session, description: RobotDescription) -> None:
        self.description = description
        self.stop = bus.serve(
            session,
            keys.description(ROBOT),
            RobotDescription,
            lambda: self.description,
            lambda _: ErrorReply(error="refused", detail="get only", side="robot"),
            bus.RejectCounter("fake robot"),
            "robot",
        )


@pytest.fixture
def describe(session: zenoh.Session) -> Iterator[Callable[[RobotDescription], Described]]:
    made: list[Described] = []

    def make(description: RobotDescription) -> Described:
        made.append(Described(session, description))
        return made[-1]

    yield make
    for d in made:
        d.stop()


def changed(status: ControllerStatus) -> bool:
    return status.lifecycle == "faulted" and "description changed" in status.lifecycle_reason


def keep_publishing(robot_side: RobotSide, condition: Callable[[], object], what: str) -> None:
    """Publish states (one per check) until ``condition`` holds."""

    def check() -> object:
        robot_side.publish(robot_side.state(NEUTRAL_POSE, ZERO))
        return condition()

    wait_until(check, 20, what)


@pytest.mark.parametrize(
    ("arm", "reason"),
    [
        ("ur5", "robot ur5 has n=6 joints; the gains are for 7"),
        ("baxter-right", "are not robot baxter-right's"),  # the states name left_s0 ..
    ],
)
def test_a_description_that_does_not_fit_keeps_the_controller_inactive(
    start_controller: Callable[..., Proc],
    robot_side: RobotSide,
    describe: Callable[[RobotDescription], Described],
    arm: str,
    reason: str,
) -> None:
    describe(model(arm).description())
    start_controller("--status-period-s", "0.1", "--no-realtime")
    keep_publishing(
        robot_side,
        lambda: any(reason in s.lifecycle_reason for s in robot_side.statuses),
        f"the controller to name the mismatch ({reason})",
    )
    status = robot_side.wait_status(lambda s: s.last_state_seq is not None, what="a status")
    assert status.lifecycle == "inactive", status.lifecycle_reason
    assert reason in status.lifecycle_reason
    assert robot_side.commands == [], "nothing commanded to an arm the gains do not fit"
    assert sum(status.rejected.values()) == 0, "the states themselves were fine"


def test_a_changed_description_faults_the_active_controller(
    start_controller: Callable[..., Proc],
    robot_side: RobotSide,
    describe: Callable[[RobotDescription], Described],
) -> None:
    served = describe(model("baxter-left").description())
    start_controller("--status-period-s", "0.1", "--no-realtime")
    robot_side.step(NEUTRAL_POSE, ZERO)  # answered: active on the described arm
    keep_publishing(
        robot_side,
        lambda: any(s.lifecycle == "active" for s in robot_side.statuses),
        "active on the described arm",
    )

    served.description = model("panda").description()  # another arm behind the same key
    keep_publishing(
        robot_side,
        lambda: next((s for s in robot_side.statuses if changed(s)), None),
        "the controller to fault on the changed description",
    )
    faulted = next(s for s in robot_side.statuses if changed(s))
    assert "robot description changed from baxter-left" in faulted.lifecycle_reason
    assert "to panda" in faulted.lifecycle_reason

    # From now on good states are not answered: the controller stays faulted.
    after = [robot_side.publish(robot_side.state(NEUTRAL_POSE, ZERO)).seq for _ in range(20)]
    status = robot_side.wait_status(
        lambda s: s.last_state_seq is not None and s.last_state_seq >= after[-1],
        what="the last state seen",
    )
    assert status.lifecycle == "faulted", status.lifecycle_reason
    assert "restart the controller" in status.lifecycle_reason
    assert all(robot_side.command_for(seq) is None for seq in after), "no command after the change"

    # The original arm back behind the key: the controller may run it again.
    served.description = model("baxter-left").description()
    keep_publishing(
        robot_side,
        lambda: any(s.lifecycle == "active" for s in robot_side.statuses[-3:]),
        "the controller active again on its own arm",
    )
