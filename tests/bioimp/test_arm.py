"""The arm model matches Rethink's figures: joints, limits, masses, kinematics, gravity."""

from __future__ import annotations

import json
from collections.abc import Iterator

import numpy as np
import pybullet as pb
import pytest

from bioimp import arm
from bioimp.arm.kinematics import link_frames
from schemas.robot import (
    EFFORT_LIMIT,
    JOINT_INERTIA_MIN,
    NEUTRAL_POSE,
    POSITION_LOWER,
    POSITION_UPPER,
    VELOCITY_LIMIT,
    joint_names,
)
from tests.support import REPO

# The source figures live outside the repository, in shared/ beside it: CI lays a copy beside
# its clone, as the workplace does beside each checkout (<repo>/../shared/baxter/).
SOURCE = REPO.parent / "shared" / "baxter" / "left_arm.json"
# Published cross-checks of the source figures (pinocchio on the xacro URDF with the electric
# gripper; own FK): holding torques at the neutral pose, Nm, and the hand's position there, m.
GRAVITY_AT_NEUTRAL = (0.0, -50.203, 0.026, -14.933, 0.197, -0.168, 0.001)
HAND_AT_NEUTRAL = (0.63393, 0.82893, 0.21935)
MASS_S0_TO_HAND = 19.71082
MASS_WITH_GRIPPER = 20.07162


@pytest.fixture(scope="module")
def client() -> Iterator[int]:
    c = arm.connect()
    yield c
    pb.disconnect(c)


def test_joints_are_named_ordered_and_limited_as_the_figures(client: int) -> None:
    handle = arm.load(client, "gripper")
    infos = [pb.getJointInfo(handle.body, j, physicsClientId=client) for j in handle.joints]
    assert tuple(i[1].decode() for i in infos) == joint_names("left")
    assert all(i[2] == pb.JOINT_REVOLUTE for i in infos)
    np.testing.assert_allclose([i[8] for i in infos], POSITION_LOWER)
    np.testing.assert_allclose([i[9] for i in infos], POSITION_UPPER)
    np.testing.assert_allclose([i[10] for i in infos], EFFORT_LIMIT)
    np.testing.assert_allclose([i[11] for i in infos], VELOCITY_LIMIT)
    movable = [
        j
        for j in range(pb.getNumJoints(handle.body, physicsClientId=client))
        if pb.getJointInfo(handle.body, j, physicsClientId=client)[2] != pb.JOINT_FIXED
    ]
    assert tuple(movable) == handle.joints, "only the seven arm joints move"


@pytest.mark.parametrize(
    ("tool", "expected"),
    [
        ("none", MASS_S0_TO_HAND),
        ("gripper", MASS_WITH_GRIPPER),
        ("saw", MASS_S0_TO_HAND + arm.SAW.mass),
    ],
)
def test_total_moving_mass_within_one_percent(client: int, tool: str, expected: float) -> None:
    handle = arm.load(client, tool)
    moving = [name for name in handle.links if name not in ("base", "torso", "left_arm_mount")]
    total = sum(handle.link_mass(name) for name in moving)
    assert total == pytest.approx(expected, rel=0.01)


def test_gravity_torques_match_the_published_holding_torques(client: int) -> None:
    handle = arm.load(client, "gripper")
    np.testing.assert_allclose(handle.gravity_torques(NEUTRAL_POSE), GRAVITY_AT_NEUTRAL, atol=0.05)


def test_forward_kinematics_agree_with_pybullet_and_the_figures(client: int) -> None:
    handle = arm.load(client, "gripper", NEUTRAL_POSE)
    frames = link_frames(NEUTRAL_POSE)
    np.testing.assert_allclose(frames["left_hand"][0], HAND_AT_NEUTRAL, atol=1e-5)
    for name in arm.MOVING_LINKS:
        position, rotation = handle.link_pose(name)
        np.testing.assert_allclose(position, frames[name][0], atol=1e-6, err_msg=name)
        np.testing.assert_allclose(rotation, frames[name][1], atol=1e-6, err_msg=name)


def test_mass_matrix_is_symmetric_positive_definite_and_gripper_is_physical(client: int) -> None:
    handle = arm.load(client, "gripper")
    m = handle.mass_matrix(NEUTRAL_POSE)
    np.testing.assert_allclose(m, m.T, atol=1e-9)
    assert np.all(np.linalg.eigvalsh(m) > 0)
    # The source's gripper inertias (0.01 kg m^2 per finger) would make W2 ~0.04 kg m^2;
    # the lumped gripper leaves it at the order of the wrist link's own.
    assert m[6, 6] < 0.005


def test_saw_blade_lies_horizontal_along_the_reach_at_neutral(client: int) -> None:
    handle = arm.load(client, "saw", NEUTRAL_POSE)
    _, rotation = handle.link_pose("saw")
    blade = rotation[:, 0]
    assert abs(blade[2]) < 1e-9
    np.testing.assert_allclose(blade[:2], [np.sqrt(0.5), np.sqrt(0.5)], atol=1e-4)


@pytest.mark.skipif(not SOURCE.is_file(), reason=f"the source figures are not at {SOURCE}")
def test_typed_figures_equal_the_source() -> None:
    source = json.loads(SOURCE.read_text())
    joints = {j["name"]: j for j in source["joints"]}
    for joint in arm.JOINTS:
        src = joints[joint.name]
        assert (joint.parent, joint.child) == (src["parent"], src["child"])
        assert joint.xyz == tuple(src["origin_xyz"]) and joint.rpy == tuple(src["origin_rpy"])
        if joint.revolute:
            limit = src["limit"]
            assert (joint.lower, joint.upper, joint.velocity, joint.effort) == (
                limit["lower"],
                limit["upper"],
                limit["velocity"],
                limit["effort"],
            )
            assert joint.damping == src["dynamics"]["damping"]
    links = {link["name"]: link for link in source["links"]}
    for link in arm.LINKS:
        src_inertial = links[link.name]["inertial"]
        if link.inertial is None:
            assert src_inertial is None
            continue
        assert link.inertial.mass == src_inertial["mass"]
        assert link.inertial.com == tuple(src_inertial["com_xyz"])
        for key, value in src_inertial["inertia"].items():
            assert getattr(link.inertial, key) == value, (link.name, key)


def test_joint_inertia_min_is_a_lower_bound_of_the_model_and_not_a_loose_one(client: int) -> None:
    """schemas.robot.JOINT_INERTIA_MIN (the stability guard's I) against the model with its
    gripper: 1 / (M^-1)_ii never below it over random postures, and it is within 10 % of the
    smallest one seen (a guard on a far lower inertia would refuse usable gains)."""
    handle = arm.load(client, "gripper")
    rng = np.random.default_rng(7)
    lower, upper = np.array(POSITION_LOWER), np.array(POSITION_UPPER)
    seen = np.full(7, np.inf)
    for _ in range(3000):
        q = lower + (upper - lower) * rng.random(7)
        seen = np.minimum(seen, 1.0 / np.diag(np.linalg.inv(handle.mass_matrix(q))))
    bound = np.array(JOINT_INERTIA_MIN)
    assert np.all(bound <= seen), (bound, seen)
    assert np.all(bound >= 0.9 * seen), (bound, seen)
