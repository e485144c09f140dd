"""Arm models (bioimp.arm.models): every model loads the same in pybullet and Pinocchio, the two
agree on its dynamics, the figures are the URDF's Baxter, the right arm mirrors the left, and
ArmSim runs other arms without changing Baxter left's run by one bit."""

from __future__ import annotations

import hashlib
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pybullet as pb
import pytest

from bioimp.arm import connect
from bioimp.arm.bullet import ArmHandle, load_model
from bioimp.arm.dynamics import Dynamics
from bioimp.arm.figures import JOINTS, LINKS
from bioimp.arm.models import MODELS, baxter_joints, figures_model, from_urdf, model, robots_dir
from schemas import decode, encode
from schemas.codec import MAX_PAYLOAD_BYTES
from schemas.description import RobotDescription
from schemas.robot import NEUTRAL_POSE
from services.robot_sim.core import ArmSim
from services.robot_sim.scenarios import Scenario

MIRROR = np.array([-1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
"""Joint signs that mirror a Baxter arm through the robot's x-z plane (S0 E0 W0 W2 turn about
axes that flip, S1 E1 W1 about axes that do not)."""
GRAVITY_TOL_NM = 1e-4
MASS_TOL_KG_M2 = 1e-5
"""Pinocchio against pybullet on the same URDF text: both double precision, so agreement is to
rounding (observed <= 1e-10 except baxter-right's 1.2e-5 Nm / 2.2e-6 kg m^2, still ~1e-6 of
its peak torque); far below any torque the loop could notice (the sim's 1 mNm damping)."""


@pytest.fixture
def client() -> Iterator[int]:
    c = connect()
    yield c
    pb.disconnect(physicsClientId=c)


def postures(name: str, count: int = 4) -> list[np.ndarray]:
    """The default posture and ``count`` random ones within the joint limits (seeded)."""
    m = model(name)
    rng = np.random.default_rng(7)
    low, high = np.array(m.position_min), np.array(m.position_max)
    return [np.array(m.default_posture)] + [
        rng.uniform(np.maximum(low, -3.0), np.minimum(high, 3.0)) for _ in range(count)
    ]


def movable_joints(arm: ArmHandle) -> list[str]:
    infos = [
        pb.getJointInfo(arm.body, i, physicsClientId=arm.client)
        for i in range(pb.getNumJoints(arm.body, physicsClientId=arm.client))
    ]
    return [info[1].decode() for info in infos if info[2] != pb.JOINT_FIXED]


@pytest.mark.parametrize("name", MODELS)
def test_every_model_loads_with_exactly_its_arm_joints_and_describes_itself(
    name: str, client: int
) -> None:
    m = model(name)
    arm = load_model(client, m, m.default_posture)
    assert sorted(movable_joints(arm)) == sorted(m.joints)
    assert Dynamics(m).model.nq == m.n == {"baxter": 14, "ur5": 6}.get(name, 7)
    np.testing.assert_allclose(arm.state()[0], m.default_posture, atol=1e-12)
    assert "<mesh" not in m.urdf and "package://" not in m.urdf
    payload = encode(m.description())
    assert len(payload) < MAX_PAYLOAD_BYTES / 2
    back = decode(RobotDescription, payload)
    assert isinstance(back, RobotDescription)
    assert back.joint_names == list(m.joints) and back.urdf == m.urdf
    if m.tool_frame is not None:
        assert m.tool_frame in arm.links


@pytest.mark.parametrize("name", MODELS)
def test_pinocchio_gravity_and_mass_matrix_match_pybullet(name: str, client: int) -> None:
    m = model(name)
    arm, dynamics = load_model(client, m), Dynamics(m)
    for q in postures(name):
        g = arm.gravity_torques(q)
        assert np.abs(g).max() > 1.0  # a posture gravity loads
        np.testing.assert_allclose(dynamics.gravity_torques(q), g, rtol=0, atol=GRAVITY_TOL_NM)
        np.testing.assert_allclose(
            dynamics.mass_matrix(q), arm.mass_matrix(q), rtol=0, atol=MASS_TOL_KG_M2
        )
        if m.tool_frame is not None:
            arm.reset(q)
            position, rotation = arm.link_pose(m.tool_frame)
            pin_position, pin_rotation = dynamics.frame_pose(q, m.tool_frame)
            np.testing.assert_allclose(pin_position, position, atol=1e-6)
            np.testing.assert_allclose(pin_rotation, rotation, atol=1e-6)


def test_both_arms_map_command_order_onto_pybullets_joint_order(client: int) -> None:
    """baxter's command order is left then right; pybullet numbers the right arm first."""
    both = model("baxter")
    assert both.joints == baxter_joints("left") + baxter_joints("right")
    arm, dynamics = load_model(client, both), Dynamics(both)
    assert arm.order is not None
    q = np.concatenate([np.array(NEUTRAL_POSE), np.zeros(7)])
    g = arm.gravity_torques(q)
    np.testing.assert_allclose(dynamics.gravity_torques(q), g, atol=GRAVITY_TOL_NM)
    # The left arm at neutral, the right straight out: different loads, each on its own arm.
    left = figures_model("none")
    with_left = load_model(client, left)
    np.testing.assert_allclose(g[:7], with_left.gravity_torques(NEUTRAL_POSE), atol=0.01)
    assert abs(g[8]) > abs(g[1]) + 5.0


def urdf_tree() -> ET.Element:
    return ET.fromstring((robots_dir() / "baxter_description/urdf/baxter.urdf").read_text())


def test_the_figures_are_example_robot_datas_baxter_left_arm_exactly(client: int) -> None:
    """Masses, COMs, inertias, joint origins, axes, limits and damping: equal to the digit
    (tolerance 0); the figures were typed from the same baxter_description. The only
    difference: the URDF hangs seven 0.1 g placeholder links (visual side frames, hand camera,
    range finder, accelerometer) on the arm, the figures none: <= 0.01 Nm of gravity torque."""
    tree = urdf_tree()
    links = {link.get("name"): link for link in tree.findall("link")}
    joints = {joint.get("name"): joint for joint in tree.findall("joint")}
    for link in LINKS[1:]:
        urdf = links.get(link.name) or links[link.name + "_link"]  # left_hand: left_hand_link
        inertial, figures = urdf.find("inertial"), link.inertial
        assert inertial is not None and figures is not None
        assert float(inertial.find("mass").get("value")) == figures.mass  # type: ignore[union-attr]
        com = [float(v) for v in inertial.find("origin").get("xyz").split()]  # type: ignore[union-attr]
        assert tuple(com) == figures.com, link.name
        tensor = inertial.find("inertia")
        assert tensor is not None
        for key in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
            assert float(tensor.get(key)) == getattr(figures, key), (link.name, key)  # type: ignore[arg-type]
    for joint in JOINTS:
        urdf = joints.get(joint.name) or joints[joint.name + "_joint"]
        origin = urdf.find("origin")
        assert origin is not None
        assert tuple(float(v) for v in origin.get("xyz").split()) == joint.xyz  # type: ignore[union-attr]
        assert tuple(float(v) for v in origin.get("rpy").split()) == joint.rpy  # type: ignore[union-attr]
        if joint.revolute:
            limit, dynamics = urdf.find("limit"), urdf.find("dynamics")
            assert urdf.find("axis").get("xyz") == "0 0 1"  # type: ignore[union-attr]
            figures_limits = (joint.lower, joint.upper, joint.velocity, joint.effort)
            urdf_limits = tuple(
                float(limit.get(k)) for k in ("lower", "upper", "velocity", "effort")
            )  # type: ignore[union-attr, arg-type]
            assert urdf_limits == figures_limits, joint.name
            assert float(dynamics.get("damping")) == joint.damping  # type: ignore[union-attr, arg-type]
    urdf_left = from_urdf(
        "left",
        ET.tostring(tree, encoding="unicode"),
        baxter_joints("left"),
        drop=("left_gripper_base_joint",),
    )
    arm, figures = load_model(client, urdf_left), load_model(client, figures_model("none"))
    for q in postures("baxter-left"):
        gravity = np.abs(arm.gravity_torques(q) - figures.gravity_torques(q)).max()
        assert 0.0 < gravity < 0.01
        assert np.abs(arm.mass_matrix(q) - figures.mass_matrix(q)).max() < 1e-3


def test_baxter_right_mirrors_baxter_left(client: int) -> None:
    """Kinematics mirror exactly; dynamics to ~2 % of the peak torque, because Rethink's URDF
    gives the right arm's links the left arm's inertials as they are (COM y offsets and
    products of inertia not mirrored)."""
    right, left = model("baxter-right"), figures_model("none")
    assert right.joints == baxter_joints("right")
    assert right.effort_max == left.effort_max and right.velocity_max == left.velocity_max
    # Mirrored ranges are the same ranges: every mirrored joint's range is symmetric.
    low, high = np.array(left.position_min), np.array(left.position_max)
    np.testing.assert_array_equal(np.minimum(MIRROR * low, MIRROR * high), right.position_min)
    tree = urdf_tree()
    inertials = {
        link.get("name"): ET.tostring(link.find("inertial"))  # type: ignore[arg-type]
        for link in tree.findall("link")
        if link.find("inertial") is not None
    }
    for link in LINKS[3:]:
        name = link.name if link.name != "left_hand" else "left_hand_link"
        assert inertials[name] == inertials[name.replace("left_", "right_", 1)]
    r, lft = Dynamics(right), Dynamics(left)
    flip = np.array([1.0, -1.0, 1.0])
    for q in postures("baxter-left"):
        p_left, _ = lft.frame_pose(q, "left_hand")
        p_right, _ = r.frame_pose(MIRROR * q, "right_hand_link")
        np.testing.assert_allclose(p_right, flip * p_left, atol=1e-9)
        g_left = lft.gravity_torques(q)
        np.testing.assert_allclose(
            r.gravity_torques(MIRROR * q), MIRROR * g_left, atol=0.02 * np.abs(g_left).max()
        )


class Bare(Scenario):
    """No partner, no tool: the figures' arm as bare as example-robot-data's right arm."""

    tool = "none"


def hold(sim: ArmSim, steps: int, push: tuple[float, float, float], link: str) -> np.ndarray:
    """A joint PD to the default posture (cap reached at 0.5 rad, 0.7 of critical damping),
    a 0.2 s push on ``link`` from step 500; returns q after every step."""
    q0 = np.array(sim.model.default_posture)
    stiffness = np.array(sim.model.effort_max) / 0.5
    damping = 1.4 * np.sqrt(stiffness * np.diag(sim.arm.mass_matrix(q0)))
    out = np.empty((steps, sim.n))
    for i in range(steps):
        if i == 500:
            assert sim.perturb(link, push, (0.0, 0.0, 0.0), 0.2)
        sim.step(stiffness * (q0 - sim.q) - damping * sim.qd)
        out[i] = sim.q
    return out


def test_in_armsim_the_right_arm_answers_a_mirrored_push_mirrored() -> None:
    left, right = ArmSim(Bare()), ArmSim(model="baxter-right")
    try:
        q_left = hold(left, 1500, (0.0, 30.0, -20.0), "left_hand")
        q_right = hold(right, 1500, (0.0, -30.0, -20.0), "right_hand_link")
    finally:
        left.close()
        right.close()
    deflection = np.abs(q_left - NEUTRAL_POSE).max()
    assert deflection > 0.02  # the push moved the arm
    assert np.abs(q_right - MIRROR * q_left).max() < 0.1 * deflection


@pytest.mark.parametrize(("name", "n"), [("panda", 7), ("ur5", 6)])
def test_panda_and_ur5_hold_their_posture_with_gravity_compensation_and_a_pd(
    name: str, n: int
) -> None:
    tool = model(name).tool_frame
    assert tool is not None
    sim = ArmSim(model=name)
    try:
        assert sim.n == n and sim.mode == "safe"
        q = hold(sim, 2000, (0.0, 0.0, -30.0), tool)
        q0 = np.array(sim.model.default_posture)
        assert sim.mode == "torque"
        assert np.abs(q[:500] - q0).max() < 1e-3  # held still before the push
        assert np.abs(q[500:700] - q0).max() > 0.01  # the push moved it
        assert np.abs(q[-1] - q0).max() < 1e-3  # and it came back
        effort = np.array(sim.model.effort_max)
        assert (np.abs(sim.effort - sim.arm.gravity_torques(sim.q)) <= effort + 1e-9).all()
    finally:
        sim.close()
    falling = ArmSim(model=name, gravity_compensation=False)
    try:
        q = hold(falling, 500, (0.0, 0.0, 0.0), tool)
        assert np.abs(q[-1] - q0).max() > 0.01  # the same PD without the gravity channel sags
    finally:
        falling.close()


def test_a_model_other_than_baxter_left_refuses_scenarios_and_wrong_length_commands() -> None:
    with pytest.raises(ValueError, match="the sawing scenario and the effects"):
        ArmSim("sawing", model="ur5")
    sim = ArmSim(model="ur5")
    try:
        for _ in range(3):
            sim.step(np.zeros(7))  # Baxter's length: counted as missing, never applied
        assert sim.missed_commands == 3 and sim.mode == "safe"
        sim.step(np.zeros(6))
        assert sim.mode == "torque"
    finally:
        sim.close()


def test_any_urdf_path_is_a_model_and_one_without_limits_is_refused(tmp_path: Path) -> None:
    inertial = '<inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>'
    link = (
        '<link name="{}">'
        + inertial
        + '<visual><geometry><mesh filename="package://x/y.stl"/></geometry></visual></link>'
    )
    joint = (
        '<joint name="j{0}" type="revolute"><parent link="l{0}"/><child link="l{1}"/>'
        '<origin xyz="0 0 0.3"/><axis xyz="0 1 0"/>{2}</joint>'
    )
    limit = '<limit lower="-1" upper="2" velocity="3" effort="40"/>'
    text = '<robot name="two">{}{}{}{}{}</robot>'.format(
        '<link name="l0"/>',
        link.format("l1"),
        link.format("l2"),
        joint.format(0, 1, limit),
        joint.format(1, 2, limit),
    )
    path = tmp_path / "two.urdf"
    path.write_text(text)
    two = model(str(path))
    assert two.joints == ("j0", "j1") and two.default_posture == (0.0, 0.0)
    assert two.effort_max == (40.0, 40.0) and "<mesh" not in two.urdf
    token = ET.fromstring(two.urdf).find("link[@name='l0']/inertial/mass")
    assert token is not None and token.get("value") == "0.0001"  # not pybullet's 1 kg
    sim = ArmSim(model=two)
    try:
        for _ in range(200):
            sim.step(np.zeros(2))
        assert np.abs(sim.q).max() < 1e-6  # gravity compensated: it stays
    finally:
        sim.close()
    (tmp_path / "bad.urdf").write_text(text.replace(limit, "", 1))
    with pytest.raises(ValueError, match="j0 must be revolute with a <limit>"):
        model(str(tmp_path / "bad.urdf"))


# --- Baxter left unchanged, bit for bit -------------------------------------------------------

RECORDED = {
    "disturbance": "214623488a1590d2f6926d3daede627e7ccb61da82b2f1fc16de745c38f3dc94",
    "sawing": "e21b8dd73215c4ebf9d9d22b7b74bfaa73eff162a422aaf1fc893f90af96ff17",
    "none": "55401b75fab9a8328477be2ab9e7641f2925e8ac6e0b3d0bfca5e97e58961fcf",
}
"""sha256 of every step's q, q_dot, effort (float64 bytes) from ``digest``, recorded with the
ArmSim from before it took a model (commit e07108c)."""
STIFFNESS = np.array([150.0, 150.0, 60.0, 60.0, 15.0, 15.0, 5.0])
DAMPING = np.array([15.0, 12.0, 4.0, 4.0, 0.6, 0.6, 0.05])


def digest(scenario: str, steps: int, **kwargs: object) -> str:
    """A PD to the start pose, a push at step 300, 60 missing commands (a watchdog trip)."""
    sim = ArmSim(scenario, seed=1, **kwargs)  # type: ignore[arg-type]
    h = hashlib.sha256()
    q0 = np.array(sim.scenario.start_pose)
    try:
        for i in range(steps):
            if i == 300:
                sim.perturb("left_lower_forearm", (0.0, 0.0, -40.0), (0.0, 0.0, 0.0), 0.2)
            command = None if 1200 <= i < 1260 else STIFFNESS * (q0 - sim.q) - DAMPING * sim.qd
            sim.step(command)
            for a in (sim.q, sim.qd, sim.effort):
                h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    finally:
        sim.close()
    return h.hexdigest()


@pytest.mark.parametrize(
    ("scenario", "steps", "kwargs"),
    [
        ("disturbance", 3000, {}),
        ("sawing", 1500, {}),
        ("none", 500, {"gravity_compensation": False}),
    ],
)
def test_baxter_left_runs_bit_for_bit_as_before_models(
    scenario: str, steps: int, kwargs: dict[str, object]
) -> None:
    assert digest(scenario, steps, **kwargs) == RECORDED[scenario]
