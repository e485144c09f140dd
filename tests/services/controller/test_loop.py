"""ControlLoop in-process, publishing over a real router: the e-stop checked again within a tick.

The loop's runner is real; the one addition is the moment of the engage, placed between the
torque computed and the command published (where a query thread engaging while the tick runs
would land), which a real race would hit only now and then.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator

import pytest
import zenoh

from bioimp.runtime.bus import CONTROL, TELEMETRY, Latest, Publisher, subscribe
from bioimp.runtime.rejects import RejectCounter
from schemas import keys
from schemas.codec import Rejected
from schemas.messages import AdaptationState, JointCommand, JointState, SafetyLimits
from schemas.presets import preset
from services.controller.runner import Runner, Tick
from services.controller.service import ControlLoop
from services.controller.settings import ControllerSettings
from tests.services.controller.test_runner import state
from tests.support import wait_until

ROBOT = "loop-test"


class EngagedDuringTick(Runner):
    """Engages the e-stop after computing the torque for state ``engage_at``."""

    def __init__(self, engage_at: int) -> None:
        super().__init__(
            preset("disturbance"), SafetyLimits(state_timeout_s=1.0), RejectCounter("t")
        )
        self.engage_at = engage_at
        self.torque_at_engage: list[float] | None = None

    def update(self, item: JointState | Rejected | None, now_ns: int) -> Tick:
        tick = super().update(item, now_ns)
        if isinstance(item, JointState) and item.seq == self.engage_at:
            self.torque_at_engage = tick.torque
            self.engage("engaged during the tick", "pytest")
        return tick


class Commands:
    def __init__(self, session: zenoh.Session) -> None:
        self.seen: list[int] = []
        self._sub = subscribe(
            session,
            keys.joint_command(ROBOT),
            JointCommand,
            lambda c, _s: self.seen.append(c.state_seq),
            RejectCounter("observer"),
        )

    def close(self) -> None:
        self._sub.undeclare()


@pytest.fixture
def commands(session_factory: Callable[[], zenoh.Session]) -> Iterator[Commands]:
    observer = Commands(session_factory())
    yield observer
    observer.close()


def test_an_estop_engaged_during_a_tick_stops_its_command(
    session: zenoh.Session, commands: Commands
) -> None:
    runner = EngagedDuringTick(engage_at=5)
    mailbox: Latest[JointState | Rejected] = Latest()
    stop = threading.Event()
    loop = ControlLoop(
        ControllerSettings(robot=ROBOT, realtime=False),
        runner,
        mailbox,
        Publisher(session, keys.joint_command(ROBOT), JointCommand, CONTROL),
        Publisher(session, keys.adaptation(ROBOT), AdaptationState, TELEMETRY),
        Publisher(session, keys.telemetry(ROBOT, "adaptation"), AdaptationState, TELEMETRY),
        stop,
    )
    loop.thread.start()
    try:
        for seq in range(5):
            mailbox.put(state(seq, time.time_ns()))
            wait_until(lambda s=seq: s in commands.seen, 10, f"the command for state {seq}")

        mailbox.put(state(5, time.time_ns()))
        wait_until(lambda: runner.estop_engaged and loop.ticks == 6, 10, "the tick of state 5")
        assert runner.torque_at_engage is not None, "the tick computed a torque"

        runner.reset_estop("done", "pytest")
        mailbox.put(state(6, time.time_ns()))
        wait_until(lambda: 6 in commands.seen, 10, "the command for state 6")
        # One publisher, delivered in order: a command for 5 would have arrived before 6's.
        assert commands.seen == [0, 1, 2, 3, 4, 6]
        assert loop.commands_sent == 6
    finally:
        stop.set()
        loop.thread.join(5)
