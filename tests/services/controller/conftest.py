"""A controller subprocess and a scripted robot side speaking the contract through bioimp.runtime.bus."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import pytest
import zenoh

from bioimp.runtime.bus import CONTROL, SAFETY, Publisher, subscribe
from bioimp.runtime.rejects import RejectCounter
from schemas import keys
from schemas.messages import AdaptationState, EStop, JointCommand, JointState
from schemas.robot import joint_names
from schemas.status import ControllerStatus
from tests.support import Proc, wait_until

ROBOT = "ctl-test"
FAST_STATUS = ("--status-period-s", "0.1")
"""Status at 10 Hz: tests wait on it to see a state handled; 1 Hz would make them slow."""
NAMES = list(joint_names())


class RobotSide:
    """Publishes JointState like a robot side; records commands, adaptation and status."""

    def __init__(self, session: zenoh.Session, robot: str = ROBOT) -> None:
        self.session = session
        self.robot = robot
        self.rejects = RejectCounter("scripted robot")
        self.states = Publisher(session, keys.joint_state(robot), JointState, CONTROL)
        self.estops = Publisher(session, keys.estop(robot), EStop, SAFETY)
        self.commands: list[JointCommand] = []
        self.adaptation: dict[int, AdaptationState] = {}
        self.statuses: list[ControllerStatus] = []
        self._subs = [
            subscribe(
                session, keys.joint_command(robot), JointCommand, self._on_command, self.rejects
            ),
            subscribe(
                session, keys.adaptation(robot), AdaptationState, self._on_adaptation, self.rejects
            ),
            subscribe(
                session,
                keys.status(robot, "controller"),
                ControllerStatus,
                self._on_status,
                self.rejects,
            ),
        ]
        self._by_state: dict[int, JointCommand] = {}
        self._cond = threading.Condition()

    def _on_command(self, command: JointCommand, _sample: zenoh.Sample) -> None:
        with self._cond:
            self.commands.append(command)
            self._by_state[command.state_seq] = command
            self._cond.notify_all()

    def _on_adaptation(self, message: AdaptationState, _sample: zenoh.Sample) -> None:
        self.adaptation[message.state_seq] = message

    def _on_status(self, message: ControllerStatus, _sample: zenoh.Sample) -> None:
        self.statuses.append(message)

    def state(
        self,
        position: Sequence[float],
        velocity: Sequence[float],
        *,
        seq: int | None = None,
        stamp_ns: int | None = None,
    ) -> JointState:
        return JointState(
            seq=self.states.next_seq() if seq is None else seq,
            stamp_ns=time.time_ns() if stamp_ns is None else stamp_ns,
            name=NAMES,
            position=list(position),
            velocity=list(velocity),
            effort=[0.0] * 7,
        )

    def publish(self, state: JointState) -> JointState:
        self.states.put(state)
        return state

    def publish_raw(self, fields: dict[str, Any]) -> int:
        """A payload the contract refuses (NaN, wrong length): json.dumps writes NaN as is."""
        seq = self.states.next_seq()
        body = {"seq": seq, "stamp_ns": time.time_ns(), "name": NAMES, "effort": [0.0] * 7}
        self.states.put_raw(json.dumps({**body, **fields}).encode())
        return seq

    def command_for(self, state_seq: int) -> JointCommand | None:
        with self._cond:
            return self._by_state.get(state_seq)

    def step(
        self, position: Sequence[float], velocity: Sequence[float]
    ) -> tuple[JointState, JointCommand]:
        """Lockstep: publish a state and wait for the command answering it.

        If the answer does not come (e.g. the first sample, before the controller's
        subscription reached this session), the same state is sent again: the controller
        answers a repeated seq without stepping the law, so this cannot skew a comparison.
        """
        state = self.publish(self.state(position, velocity))
        deadline = time.monotonic() + 10.0
        with self._cond:
            while state.seq not in self._by_state:
                if time.monotonic() > deadline:
                    raise AssertionError(f"no command for state seq {state.seq}")
                if not self._cond.wait(0.5):  # re-stamped, or it would be stale by now
                    state = state.model_copy(update={"stamp_ns": time.time_ns()})
                    self.states.put(state)
            return state, self._by_state[state.seq]

    def wait_status(
        self,
        condition: Callable[[ControllerStatus], bool],
        timeout: float = 10.0,
        what: str = "status",
    ) -> ControllerStatus:
        """The first status published from now on that satisfies ``condition``."""
        start = len(self.statuses)

        def found() -> ControllerStatus | None:
            return next((s for s in self.statuses[start:] if condition(s)), None)

        status = wait_until(found, timeout, what)
        assert status is not None
        return status

    def wait_adaptation(self, state_seq: int) -> AdaptationState:
        adaptation = wait_until(
            lambda: self.adaptation.get(state_seq), 5, f"adaptation {state_seq}"
        )
        assert adaptation is not None
        return adaptation

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


@pytest.fixture
def start_controller(procs: Callable[..., Proc], router: str) -> Callable[..., Proc]:
    def start(*options: str) -> Proc:
        proc = procs(
            "controller", "--connect", router, "--robot", ROBOT, *options, name="controller"
        )
        proc.wait_output("controller ready")
        return proc

    return start


@pytest.fixture
def robot_side(session: zenoh.Session) -> Iterator[RobotSide]:
    side = RobotSide(session)
    yield side
    side.close()
