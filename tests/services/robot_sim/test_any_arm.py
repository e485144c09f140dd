"""``bioimp sim --model``: the sim serves its description, and the unchanged controller closes
the loop on other arms, 7 joints or 6 (real router, sim and controller processes)."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import pytest
import zenoh

from bioimp.arm.dynamics import Dynamics
from bioimp.arm.models import model
from bioimp.runtime import bus
from schemas import keys
from schemas.description import RobotDescription
from schemas.messages import AdaptationState, Perturbation, Vec3
from schemas.presets import (
    RULE_CAP_NM,
    RULE_ERROR_AT_CAP_RAD,
    RULE_ETA_ZETA,
    RULE_K_RANGE,
    preset,
)
from services.robot_sim.core import ArmSim
from tests.support import Proc, wait_until

ROBOT = "any-arm"
QUERY_S = 10.0


def sim(procs: Callable[..., Proc], router: str, *args: str) -> Proc:
    return procs("sim", "--connect", router, "--robot", ROBOT, *args, name="sim")


@pytest.mark.parametrize("arm", ["baxter-left", "baxter-right", "panda", "ur5"])
def test_the_sim_serves_the_description_of_its_model(
    procs: Callable[..., Proc], router: str, session: zenoh.Session, arm: str
) -> None:
    sim(procs, router, "--model", arm, "--no-gravity-compensation")
    (reply,) = wait_until(
        lambda: bus.query(session, keys.description(ROBOT), RobotDescription, timeout=QUERY_S),
        60,
        "the description queryable",
    )
    assert reply.value == model(arm).description(gravity_compensated=False)
    # Get only: a set (even of the same description) is refused, structured.
    (refused,) = bus.query(
        session, keys.description(ROBOT), RobotDescription, reply.value, timeout=QUERY_S
    )
    assert refused.error is not None and refused.error.error == "refused"
    assert refused.error.side == "robot"


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--model", "panda", "--effects", "friction"), "Baxter left's geometry"),
        (("--model", "baxter-right", "--scenario", "sawing"), "Baxter left's geometry"),
        (("--model", "no/such/arm.urdf"), "cannot start the simulation"),
    ],
)
def test_the_sim_refuses_what_a_model_cannot_run(
    procs: Callable[..., Proc], router: str, args: tuple[str, ...], message: str
) -> None:
    proc = sim(procs, router, *args)
    wait_until(lambda: not proc.alive(), 60, "the sim to refuse")
    assert proc.stop() == 2
    assert message in proc.output


@pytest.mark.parametrize("arm_name", ["panda", "ur5"])
def test_the_preset_of_another_arm_follows_the_rule(arm_name: str) -> None:
    """schemas/presets.py's PANDA and UR5 from the models (docs/controller.md "Presets for
    other arms")."""
    arm = model(arm_name)
    inertia = np.diag(Dynamics(arm).mass_matrix(np.array(arm.default_posture)))
    cap = np.minimum(arm.effort_max, RULE_CAP_NM)
    k_max = cap / RULE_ERROR_AT_CAP_RAD
    gains, paper = preset(arm_name), preset("disturbance")
    eta = [float(f"{e:.2g}") for e in 2 * RULE_ETA_ZETA * np.sqrt(inertia)]
    assert gains.eta == eta
    assert gains.k_max == pytest.approx(k_max)
    assert gains.k_min == pytest.approx(k_max / RULE_K_RANGE)
    assert gains.beta == pytest.approx(k_max / 200.0)
    assert (gains.pi, gains.delta, gains.a, gains.b) == (paper.pi, paper.delta, paper.a, paper.b)
    assert gains.alpha == paper.alpha[: arm.n]
    assert gains.q_desired is None


class Adaptation:
    def __init__(self, session: zenoh.Session) -> None:
        self.by_seq: dict[int, AdaptationState] = {}
        self.sub = bus.subscribe(
            session,
            keys.adaptation(ROBOT),
            AdaptationState,
            lambda m, _s: self.by_seq.__setitem__(m.state_seq, m),
            bus.RejectCounter("test"),
        )


@pytest.mark.parametrize(
    ("arm", "gains", "link"),
    [
        ("baxter-right", "disturbance", "right_wrist"),
        ("panda", "panda", "panda_link7"),
        ("ur5", "ur5", "wrist_3_link"),  # 6 joints: length-n messages end to end
    ],
)
def test_the_unchanged_controller_holds_and_stiffens_on_another_arm(
    procs: Callable[..., Proc],
    router: str,
    session: zenoh.Session,
    arm: str,
    gains: str,
    link: str,
) -> None:
    seen = Adaptation(session)
    proc = sim(procs, router, "--model", arm, "--clock", "lockstep", "--duration-s", "4")
    procs("controller", "--connect", router, "--robot", ROBOT, "--preset", gains,
          "--no-realtime", name="controller")  # fmt: skip
    wait_until(lambda: len(seen.by_seq) > 1000, 120, "a second of control")
    at = max(seen.by_seq)
    perturb = bus.Publisher(session, keys.perturb(ROBOT), Perturbation, bus.TELEMETRY)
    perturb.put(
        Perturbation(
            seq=0, stamp_ns=time.time_ns(), link=link, force=Vec3(y=40.0, z=-20.0), duration_s=0.5
        )
    )
    wait_until(lambda: not proc.alive(), 180, "the 4 s run to finish")
    assert proc.stop() == 0, proc.output[-2000:]
    seen.sub.undeclare()
    runs = [seen.by_seq[s] for s in sorted(seen.by_seq)]
    k_min = np.array(preset(gains).k_min)
    before = [a for a in runs if 200 <= a.state_seq <= at]
    error_before = np.abs([a.error for a in before]).max()
    assert error_before < 0.01, f"holds the posture: {error_before:.4f} rad before"
    assert np.array([a.stiffness for a in before]).max(axis=0) == pytest.approx(k_min, rel=0.05)
    during = np.array([a.stiffness for a in runs if a.state_seq > at]).max(axis=0)
    assert (during > 3.0 * k_min).any(), f"stiffens under the push: K peaks {during.round(1)}"
    assert {len(a.torque) for a in runs} == {model(arm).n}
    caps = np.array(model(arm).effort_max)
    assert (np.abs([a.torque for a in runs]) <= caps + 1e-9).all(), "within the arm's caps"


@pytest.mark.parametrize(
    ("arm", "link", "signs"),
    [("baxter-right", "right_wrist", (1.0, -1.0, 1.0)), ("panda", "panda_link7", (1.0, 1.0, 1.0))],
)
def test_the_disturbance_grips_the_last_joints_link_and_mirrors_for_the_right_arm(
    arm: str, link: str, signs: tuple[float, ...]
) -> None:
    """The right arm is the left's mirror image through the world's x-z plane (at the same
    angles its wrist is the left's with y negated), so it is pushed with the left's force, y
    negated."""
    left, other = ArmSim("disturbance", seed=3), ArmSim("disturbance", seed=3, model=arm)
    try:
        if arm == "baxter-right":
            assert other.arm.link_pose(link)[0] == pytest.approx(
                left.arm.link_pose("left_wrist")[0] * np.array(signs), abs=1e-3
            )
        while other.sim_time < 5.0:  # into the shaking
            left.step(None)
            other.step(None)
        assert other.partner.link == link and other.partner.phase == "shaking"
        assert np.linalg.norm(left.partner.force) > 1.0
        assert other.partner.force == pytest.approx(left.partner.force * np.array(signs))
    finally:
        left.close()
        other.close()
