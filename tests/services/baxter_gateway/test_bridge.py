"""The gateway's pure rules: Baxter's whole-robot joint_states by name, saturation, state ages."""

from __future__ import annotations

import math
import random

import pytest

from schemas.messages import SafetyLimits
from services.baxter_gateway.bridge import (
    ArmIndex,
    ArmSample,
)
from services.robot_side.limits import overspeed, saturate
from services.robot_side.stamps import StateStamps

# One /robot/joint_states message from a real Baxter: every joint, sorted by name.
BAXTER_NAMES = (
    "head_nod", "head_pan",
    "left_e0", "left_e1", "left_s0", "left_s1", "left_w0", "left_w1", "left_w2",
    "right_e0", "right_e1", "right_s0", "right_s1", "right_w0", "right_w1", "right_w2",
    "torso_t0",
)  # fmt: skip
ARM_ORDER = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")


def whole_robot_message(names: tuple[str, ...]) -> tuple[list[float], list[float], list[float]]:
    """Values that say which joint they belong to: 0.01 * (index in S0..W2 + 1), per side."""

    def value(name: str, scale: float) -> float:
        side, _, joint = name.partition("_")
        if joint not in ARM_ORDER:
            return -12.566 if name == "torso_t0" else 9.0
        return scale * (ARM_ORDER.index(joint) + 1) * (1.0 if side == "left" else -1.0)

    return (
        [value(n, 0.01) for n in names],
        [value(n, 0.1) for n in names],
        [value(n, 1.0) for n in names],
    )


def test_alphabetical_seventeen_joints_map_to_s0_w2_by_name() -> None:
    position, velocity, effort = whole_robot_message(BAXTER_NAMES)
    sample = ArmIndex("left").extract(BAXTER_NAMES, position, velocity, effort)

    assert sample == ArmSample(
        position=(0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07),
        velocity=tuple(0.1 * k for k in range(1, 8)),
        effort=(1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0),
    )
    right = ArmIndex("right").extract(BAXTER_NAMES, position, velocity, effort)
    assert not isinstance(right, str) and right.position[0] == -0.01


def test_any_order_and_extra_joints_map_the_same() -> None:
    names = list(BAXTER_NAMES) + ["l_gripper_l_finger_joint", "l_gripper_r_finger_joint"]
    random.Random(7).shuffle(names)
    index = ArmIndex("left")
    sample = index.extract(names, *whole_robot_message(tuple(names)))
    assert not isinstance(sample, str)
    assert sample.position == (0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07)
    # A different name list is looked up again, not served from the previous one.
    again = index.extract(BAXTER_NAMES, *whole_robot_message(BAXTER_NAMES))
    assert not isinstance(again, str) and again.position == sample.position


def test_unusable_messages_say_why() -> None:
    index = ArmIndex("left")
    without_w2 = tuple(n for n in BAXTER_NAMES if n != "left_w2")
    assert index.extract(without_w2, *whole_robot_message(without_w2)) == "missing_joint"
    position, velocity, effort = whole_robot_message(BAXTER_NAMES)
    assert index.extract(BAXTER_NAMES, position, velocity, effort[:7]) == "length_mismatch"
    position[BAXTER_NAMES.index("left_e1")] = math.nan
    assert index.extract(BAXTER_NAMES, position, velocity, effort) == "not_finite"


ZERO = [0.0] * 7
LONG_S = 1.0
"""A second since the last forward: the rate limit (1000 Nm/s) allows 1000 Nm, i.e. no limit."""


def test_saturation_clamps_effort_and_stops_pushing_past_a_limit() -> None:
    limits = SafetyLimits(effort_max=[40.0, 40.0, 40.0, 40.0, 10.0, 10.0, 10.0])
    inside = [0.0, -0.5, 0.0, 1.0, 0.0, 1.0, 0.0]
    asked = [100.0, -100.0, 5.0, -5.0, 11.0, -11.0, 2.0]
    torques, acted = saturate(asked, limits, inside, ZERO, LONG_S)
    assert torques == [40.0, -40.0, 5.0, -5.0, 10.0, -10.0, 2.0]
    assert acted == {"effort"}

    at_limits = list(inside)
    at_limits[1] = limits.position_max[1] + 0.01  # S1 beyond its upper limit
    at_limits[3] = limits.position_min[3]  # E1 on its lower limit
    torques, acted = saturate([0.0, 3.0, 0.0, -3.0, 0.0, 0.0, 0.0], limits, at_limits, ZERO, 1.0)
    assert torques == [0.0] * 7 and acted == {"position"}
    torques, acted = saturate([0.0, -3.0, 0.0, 3.0, 0.0, 0.0, 0.0], limits, at_limits, ZERO, 1.0)
    assert torques == [0.0, -3.0, 0.0, 3.0, 0.0, 0.0, 0.0] and acted == frozenset()


def test_saturation_limits_how_fast_a_forwarded_torque_changes() -> None:
    limits = SafetyLimits(effort_rate_max=[1000.0] * 4 + [200.0] * 3)
    inside = [0.0, -0.5, 0.0, 1.0, 0.0, 1.0, 0.0]
    previous = [10.0, -10.0, 0.0, 0.0, 1.0, 1.0, 1.0]
    asked = [40.0, 40.0, 0.5, -0.5, 5.0, -5.0, 1.1]
    torques, acted = saturate(asked, limits, inside, previous, 0.01)  # 10 ms: 10 / 2 Nm
    assert torques == pytest.approx([20.0, 0.0, 0.5, -0.5, 3.0, -1.0, 1.1], abs=1e-12)
    assert acted == {"rate"}
    # A lowered cap applies at once: the cap comes after the rate limit.
    capped = limits.model_copy(update={"effort_max": [5.0] * 7})
    torques, acted = saturate(asked, capped, inside, previous, 0.01)
    assert torques == pytest.approx([5.0, 0.0, 0.5, -0.5, 3.0, -1.0, 1.1], abs=1e-12)
    assert acted == {"effort", "rate"}
    # Torque pushing past a limit is removed as a ramp, not a step.
    beyond = list(inside)
    beyond[0] = limits.position_max[0] + 0.01
    torques, _ = saturate([10.0] + ZERO[1:], limits, beyond, [10.0] + ZERO[1:], 0.001)
    assert torques[0] == pytest.approx(9.0)


def test_overspeed_names_the_first_fast_joint() -> None:
    limits = SafetyLimits()
    assert overspeed([0.0, 1.4, 0.0, -1.4, 3.9, 0.0, 0.0], limits) is None
    assert overspeed([0.0, 0.0, -1.6, 0.0, 4.1, 0.0, 0.0], limits) == 2


def test_state_stamps_know_recent_states_only() -> None:
    stamps = StateStamps(size=4)
    for seq in range(10):
        stamps.record(seq, seq * 10_000_000)  # one state every 10 ms
    assert stamps.last_seq == 9
    assert stamps.age_s(9, 95_000_000) == 0.005
    assert stamps.age_s(6, 95_000_000) == 0.035
    assert stamps.age_s(5, 95_000_000) is None  # overwritten: too old to know
    assert stamps.age_s(10, 95_000_000) is None  # never published
