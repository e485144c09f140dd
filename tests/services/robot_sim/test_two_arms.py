"""``bioimp sim --robots baxter-left,baxter-right``: one sim process, both Baxter arms in one
world, each its own robot id with its own controller (real router, sim and two controller
processes): they adapt independently and an e-stop holds one arm only."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import pytest
import zenoh

from bioimp.arm.models import model
from bioimp.runtime import bus
from schemas import keys
from schemas.description import BAXTER_ARMS, RobotDescription
from schemas.messages import AdaptationState, EStop, EStopReport, Perturbation, Vec3
from schemas.presets import preset
from schemas.status import RobotStatus
from services.robot_sim.core import Arms, ArmSim
from tests.support import Proc, wait_until

LEFT, RIGHT = BAXTER_ARMS
QUERY_S = 10.0


def test_an_arm_of_two_steps_as_it_does_alone() -> None:
    """The world steps both arms once per physics step; the left arm's trajectory is the one
    it has alone (the arms share no body: fixed torso, no collision shapes)."""
    alone, both = ArmSim(model=LEFT), Arms(BAXTER_ARMS)
    try:
        left, right = both.sims
        assert left.client == right.client and left.arm.body != right.arm.body
        push = np.array([2.0, -3.0, 1.0, 2.0, 0.5, -0.5, 0.2])
        right.engage_estop("test", "pytest")
        for _ in range(300):
            alone.step(push)
            both.step([push, -push])
        assert np.array_equal(alone.q, left.q) and np.array_equal(alone.qd, left.qd)
        assert (left.mode, right.mode) == ("torque", "estop")
        assert np.abs(right.q - np.array(right.model.default_posture)).max() < 1e-3
    finally:
        alone.close()
        both.close()


class Watch:
    """Every AdaptationState and RobotStatus of both arms."""

    def __init__(self, session: zenoh.Session) -> None:
        self.adaptation: dict[str, dict[int, AdaptationState]] = {LEFT: {}, RIGHT: {}}
        self.status: dict[str, list[RobotStatus]] = {LEFT: [], RIGHT: []}
        rejects = bus.RejectCounter("test")
        self.subs = [
            sub
            for arm in BAXTER_ARMS
            for sub in (
                bus.subscribe(
                    session, keys.adaptation(arm), AdaptationState,
                    lambda m, _s, a=arm: self.adaptation[a].__setitem__(m.state_seq, m), rejects,
                ),
                bus.subscribe(
                    session, keys.status(arm, "robot"), RobotStatus,
                    lambda m, _s, a=arm: self.status[a].append(m), rejects,
                ),
            )
        ]  # fmt: skip

    def stiffness(self, arm: str, after: int = 0) -> np.ndarray:
        return np.array([a.stiffness for s, a in sorted(self.adaptation[arm].items()) if s > after])

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()


def test_two_arms_in_one_sim_adapt_and_stop_independently(
    procs: Callable[..., Proc], router: str, session: zenoh.Session
) -> None:
    watch = Watch(session)
    procs("sim", "--connect", router, "--robots", ",".join(BAXTER_ARMS), "--clock", "lockstep",
          name="sim")  # fmt: skip
    for arm in BAXTER_ARMS:
        procs("controller", "--connect", router, "--robot", arm, "--preset", "disturbance",
              "--no-realtime", name=f"controller-{arm}")  # fmt: skip

    # Each robot id describes its own arm.
    for arm in BAXTER_ARMS:
        (reply,) = wait_until(
            lambda a=arm: bus.query(
                session, keys.description(a), RobotDescription, timeout=QUERY_S
            ),
            60,
            f"{arm}'s description",
        )
        assert reply.value == model(arm).description()
    wait_until(
        lambda: min(len(watch.adaptation[a]) for a in BAXTER_ARMS) > 1000, 120, "a second of both"
    )

    # A push on the right wrist stiffens the right arm; the left one stays at K_min.
    at = max(watch.adaptation[RIGHT])
    perturb = bus.Publisher(session, keys.perturb(RIGHT), Perturbation, bus.TELEMETRY)
    perturb.put(
        Perturbation(
            seq=0, stamp_ns=time.time_ns(), link="right_wrist", force=Vec3(y=40.0, z=-20.0),
            duration_s=0.5,
        )
    )  # fmt: skip
    k_min = np.array(preset("disturbance").k_min)
    wait_until(
        lambda: len(watch.stiffness(RIGHT, at)) and (watch.stiffness(RIGHT, at) > 3 * k_min).any(),
        120,
        "the right arm to stiffen",
    )
    wait_until(lambda: max(watch.adaptation[LEFT]) > at + 1000, 120, "the left arm past the push")
    left = watch.stiffness(LEFT, 200)
    assert left.max(axis=0) == pytest.approx(k_min, rel=0.05), "the left arm stays compliant"
    assert left.min(axis=0) == pytest.approx(k_min, rel=0.05)

    # An e-stop on the left robot id holds the left arm only: the right one is still commanded.
    estop = bus.Publisher(session, keys.estop(LEFT), EStop, bus.SAFETY)
    estop.put(EStop(seq=0, stamp_ns=time.time_ns(), engaged=True, reason="test", source="pytest"))
    wait_until(lambda: watch.status[LEFT][-1].mode == "estop", 60, "the left arm in e-stop")
    since = len(watch.status[RIGHT])
    wait_until(lambda: len(watch.status[RIGHT]) > since + 1, 60, "two more right statuses")
    later = watch.status[RIGHT][since:]
    assert all(s.mode == "torque" and not s.estop_engaged for s in later), later
    assert later[-1].steps > later[0].steps
    right_states = len(watch.adaptation[RIGHT])
    wait_until(lambda: len(watch.adaptation[RIGHT]) > right_states + 500, 60, "right commanded")
    for arm, engaged in ((LEFT, True), (RIGHT, False)):
        replies = bus.query(session, keys.estop(arm), EStopReport, timeout=QUERY_S)
        (robot_side,) = [
            r.value for r in replies if r.value is not None and r.value.side == "robot"
        ]
        assert robot_side.engaged is engaged, arm
    assert watch.status[LEFT][-1].mode == "estop"
    watch.close()
    for pub in (perturb, estop):
        pub.undeclare()
