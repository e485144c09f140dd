"""The /robot_description reader (standard library only: runs without ROS)."""

from __future__ import annotations

import math

import pytest

from bioimp.arm.figures import ARM_JOINTS
from bioimp.arm.urdf import urdf_text
from services.ros2_gateway.urdf import DescriptionError, parse


def robot(*joints: str) -> str:
    return f'<robot name="r">{"".join(joints)}</robot>'


def test_the_baxter_arm_gives_its_seven_joints_in_order_with_the_figures_limits() -> None:
    d = parse(urdf_text("saw"))
    assert d.robot == "baxter_left_arm"
    assert [(j.name, j.lower, j.upper, j.effort_nm, j.velocity) for j in d.joints] == [
        (j.name, j.lower, j.upper, j.effort, j.velocity) for j in ARM_JOINTS
    ]


def test_continuous_and_prismatic_joints_move_fixed_ones_do_not() -> None:
    d = parse(
        robot(
            '<joint name="base" type="fixed"/>',
            '<joint name="wheel" type="continuous"><limit effort="-3"/></joint>',
            '<joint name="slide" type="prismatic"><limit lower="0" upper="0.1" effort="50"'
            ' velocity="0.2"/></joint>',
        )
    )
    wheel, slide = d.joints
    assert (wheel.name, wheel.lower, wheel.upper, wheel.effort_nm) == (
        "wheel",
        -math.inf,
        math.inf,
        3.0,
    )
    assert math.isinf(wheel.velocity)
    assert (slide.kind, slide.upper, slide.effort_nm, slide.velocity) == (
        "prismatic",
        0.1,
        50.0,
        0.2,
    )


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("<robot", "not_xml"),
        ("<sdf/>", "not_urdf"),
        (robot('<joint name="a" type="fixed"/>'), "no_joints"),
        (robot('<joint name="a" type="revolute"/>'), "no_limit"),
        (robot('<joint type="revolute"><limit/></joint>'), "unnamed_joint"),
        (robot('<joint name="a" type="revolute"><limit effort="x"/></joint>'), "bad_limit"),
        (robot('<joint name="a" type="revolute"><limit upper="nan"/></joint>'), "bad_limit"),
        (robot(*['<joint name="a" type="continuous"/>'] * 2), "duplicate_joint"),
    ],
)
def test_an_unusable_description_is_refused_with_a_reason(text: str, reason: str) -> None:
    with pytest.raises(DescriptionError) as refused:
        parse(text)
    assert refused.value.reason == reason
