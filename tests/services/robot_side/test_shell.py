"""One behaviour check of the robot-side shell, run against both robot sides: the simulator
(``bioimp sim``, real pybullet) and the gateway (``bioimp gateway`` in front of the Baxter
emulator on a real rosmaster). Whatever the backend, the contract's robot side answers the
same way: limits get/set and refusal, a bad command counted and not applied, the watchdog
into safe on silence, the e-stop latched against commands and reset by a query."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import pytest
import zenoh
from pydantic import BaseModel

from bioimp.arm.models import model
from bioimp.runtime import bus
from bioimp.runtime.bus import QueryReply
from bioimp.runtime.settings import ServiceSettings
from schemas import keys
from schemas.codec import encode
from schemas.description import RobotDescription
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
from schemas.status import RobotStatus
from tests.services.baxter_gateway.ros_stack import RosMaster, start_stack, stop_stack
from tests.support import Proc, on_free_port, wait_until

M = TypeVar("M", bound=BaseModel)
ROBOT = "baxter-left"
WAIT_S = 90.0
"""Upper bound for anything to happen on a loaded 2-core machine; normally a second or two."""
QUERY_S = 10.0


@dataclass
class RobotSide:
    """A running robot side as the rest of the system sees it: its keys on the bus."""

    backend: str
    session: zenoh.Session
    statuses: bus.StatusLog[RobotStatus]
    commanding: threading.Event
    bad_label: str
    """The counter label of a NaN effort (the gateway counts by the decoder's reason)."""

    def status_after(self, predicate: Callable[[RobotStatus], bool], what: str) -> RobotStatus:
        """The first status published from now on that matches ``predicate``."""
        since = time.time_ns()
        found = self.statuses.wait(lambda s: s.stamp_ns > since and predicate(s), WAIT_S)
        assert found is not None, f"{self.backend}: no status with {what}: {self.statuses.latest}"
        return found

    def query(self, key: str, model: type[M], payload: BaseModel | None = None) -> QueryReply[M]:
        """The one reply to a get (or a set, with ``payload``): only the robot side serves."""
        (reply,) = bus.query(self.session, key, model, payload, timeout=QUERY_S)
        return reply


def answering(session: zenoh.Session, commanding: threading.Event) -> Callable[[], None]:
    """Answer every JointState with zero torque while ``commanding`` is set, like a controller."""
    pub = bus.Publisher(session, keys.joint_command(ROBOT), JointCommand, bus.CONTROL)
    lock = threading.Lock()  # the publisher must not be undeclared while in use

    def on_state(state: JointState, _sample: zenoh.Sample) -> None:
        with lock:
            if commanding.is_set():
                pub.put(
                    JointCommand(
                        seq=pub.next_seq(),
                        stamp_ns=time.time_ns(),
                        state_seq=state.seq,
                        effort=[0.0] * 7,
                    )
                )

    sub = bus.subscribe(
        session, keys.joint_state(ROBOT), JointState, on_state, bus.RejectCounter("test")
    )

    def close() -> None:
        with lock:
            commanding.clear()
            sub.undeclare()
            pub.undeclare()

    return close


@pytest.fixture(params=["sim", "gateway"])
def robot_side(
    request: pytest.FixtureRequest, procs: Callable[..., Proc], tmp_path: Path
) -> Iterator[RobotSide]:
    started: list[Proc] = []
    stack = None
    if request.param == "sim":

        def start_router(port: int) -> str:
            endpoint = f"tcp/127.0.0.1:{port}"
            procs("router", "--listen", endpoint, name="router").wait_output("router ready", 60)
            return endpoint

        router = on_free_port(start_router)
        procs("sim", "--connect", router, "--robot", ROBOT, "--clock", "realtime", name="sim")
        session = bus.open_session(ServiceSettings(connect=[router]), wait_s=10)
        label = "non_finite"
    else:
        ros_python: str = request.getfixturevalue("ros_python")
        master: RosMaster = request.getfixturevalue("ros_master")
        stack = start_stack(started, ros_python, master, tmp_path)
        session, label = stack.session, "validation"
    statuses = bus.StatusLog(
        session, keys.status(ROBOT, "robot"), RobotStatus, bus.RejectCounter("test")
    )
    commanding = threading.Event()
    stop_answering = answering(session, commanding)
    try:
        wait_until(lambda: bus.alive(session, keys.health(ROBOT, "robot")), WAIT_S, "health/robot")
        yield RobotSide(request.param, session, statuses, commanding, label)
    finally:
        stop_answering()
        statuses.undeclare()
        if stack is None:
            session.close()
        stop_stack([*started, stack.gateway] if stack else [], stack)


def test_the_shell_behaves_the_same_on_both_robot_sides(robot_side: RobotSide) -> None:
    side = robot_side
    # Limits: reported by the robot side, a proposal adopted, an invalid one refused by field.
    report = side.query(keys.limits(ROBOT), LimitsReport)
    assert report.value is not None and report.value.side == "robot"
    proposed = SafetyLimits(command_timeout_s=0.1, state_timeout_s=0.2, revision=5)
    ack = side.query(keys.limits(ROBOT), Ack, proposed)
    assert ack.value is not None
    assert (ack.value.side, ack.value.revision) == ("robot", 5)
    assert side.query(keys.limits(ROBOT), LimitsReport).value == LimitsReport(
        side="robot", limits=proposed
    )
    invalid = encode(proposed).replace(b'"command_timeout_s":0.1', b'"command_timeout_s":-1')
    (refused,) = list(side.session.get(keys.limits(ROBOT), payload=invalid, timeout=QUERY_S))
    assert refused.err is not None
    error = ErrorReply.model_validate_json(refused.err.payload.to_bytes())
    assert error.error == "validation" and error.side == "robot"
    assert [v.field for v in error.violations] == ["command_timeout_s"]
    side.status_after(lambda s: s.limits_revision == 5 and s.mode == "safe", "limits revision 5")

    # The description: the arm it runs (Baxter left, gravity compensated), get only.
    described = side.query(keys.description(ROBOT), RobotDescription).value
    assert described == model("baxter-left").description(gravity_compensated=True)
    kept = side.query(keys.description(ROBOT), RobotDescription, described).error
    assert kept is not None and (kept.error, kept.side) == ("refused", "robot")
    side.status_after(lambda s: s.rejected.get("read_only") == 1, "the set counted")

    # A bad command (NaN effort) is counted and not applied: the side never enters torque mode.
    before = side.status_after(lambda s: True, "a status").rejected.get(side.bad_label, 0)
    bad = bus.Publisher(side.session, keys.joint_command(ROBOT), JointCommand, bus.SAFETY)
    good = JointCommand(seq=0, stamp_ns=time.time_ns(), state_seq=0, effort=[0.0] * 7)
    bad.put_raw(good.model_dump_json().replace("[0.0,", "[NaN,", 1).encode())
    bad.undeclare()
    counted = side.status_after(lambda s: s.rejected.get(side.bad_label, 0) > before, "it counted")
    assert counted.mode == "safe" and counted.rejected.get(side.bad_label) == before + 1
    assert all(s.mode == "safe" for s in side.statuses.all())

    # Commands put it in torque mode; their silence trips the watchdog into safe.
    side.commanding.set()
    commanded = side.status_after(lambda s: s.mode == "torque", "torque mode")
    side.commanding.clear()
    tripped = side.status_after(lambda s: s.mode == "safe", "safe mode after silence")
    assert tripped.watchdog_trips > commanded.watchdog_trips

    # The e-stop: engaged by a query, latched against fresh commands, reset on estop/reset.
    engage = EStop(seq=0, stamp_ns=time.time_ns(), engaged=True, reason="shell", source="pytest")
    assert side.query(keys.estop(ROBOT), Ack, engage).value == Ack(side="robot")
    assert side.query(keys.estop(ROBOT), EStopReport).value == EStopReport(
        side="robot", engaged=True, reason="shell", source="pytest"
    )
    side.commanding.set()
    latched = side.status_after(lambda s: s.mode == "estop", "e-stop mode")
    assert latched.estop_engaged
    side.status_after(lambda s: s.steps > latched.steps, "a status while commanded")
    assert side.statuses.latest is not None and side.statuses.latest.mode == "estop"
    release = EStop(seq=1, stamp_ns=time.time_ns(), engaged=False, source="pytest")
    assert side.query(keys.estop(ROBOT), ErrorReply, release).error is not None  # not here
    assert side.query(keys.estop_reset(ROBOT), Ack, release).value == Ack(side="robot")
    reported = side.query(keys.estop(ROBOT), EStopReport).value
    assert reported is not None and not reported.engaged
    side.status_after(lambda s: s.mode == "torque" and not s.estop_engaged, "torque after reset")
