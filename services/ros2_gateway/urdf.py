"""A URDF (as robot_state_publisher serves it on /robot_description) to joint names and limits.

Standard library only, so the gateway's Zenoh side and the tests can read a description without
ROS. The moving joints are taken in document order: ros2_control configurations usually list a
forward controller's joints that way, so it is the default command order.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

MOVING = ("revolute", "continuous", "prismatic")
"""URDF joint types that move (fixed, floating and planar joints carry no effort command)."""


class DescriptionError(ValueError):
    """The text is not a URDF with moving joints; ``reason`` is a short code for counters."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass(frozen=True, slots=True)
class JointLimits:
    name: str
    kind: str
    lower: float
    """rad (m for prismatic); -inf for a continuous joint."""
    upper: float
    effort_nm: float
    """Nm (N for prismatic): the URDF's ``effort`` limit; inf where the URDF gives none."""
    velocity: float
    """rad/s (m/s for prismatic); inf where the URDF gives none."""


@dataclass(frozen=True, slots=True)
class Description:
    robot: str
    joints: tuple[JointLimits, ...]
    urdf: str

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)


def _number(element: ET.Element | None, attribute: str, default: float) -> float:
    if element is None or attribute not in element.attrib:
        return default
    text = element.attrib[attribute]
    try:
        value = float(text)
    except ValueError:
        raise DescriptionError("bad_limit", f"{attribute}={text!r} is not a number") from None
    if math.isnan(value):
        raise DescriptionError("bad_limit", f"{attribute} is NaN")
    return value


def parse(urdf: str) -> Description:
    """The robot's moving joints with their limits; DescriptionError if it is not usable."""
    try:
        root = ET.fromstring(urdf)
    except ET.ParseError as e:
        raise DescriptionError("not_xml", str(e)) from None
    if root.tag != "robot":
        raise DescriptionError("not_urdf", f"root element is <{root.tag}>, not <robot>")
    joints = []
    for joint in root.iter("joint"):
        kind = joint.attrib.get("type", "")
        name = joint.attrib.get("name", "")
        if kind not in MOVING:
            continue
        if not name:
            raise DescriptionError("unnamed_joint", f"a {kind} joint has no name")
        limit = joint.find("limit")
        if kind != "continuous" and limit is None:
            raise DescriptionError("no_limit", f"{kind} joint {name} has no <limit>")
        lower, upper = -math.inf, math.inf
        if kind != "continuous":
            lower, upper = _number(limit, "lower", 0.0), _number(limit, "upper", 0.0)
        joints.append(
            JointLimits(
                name,
                kind,
                lower,
                upper,
                abs(_number(limit, "effort", math.inf)),
                abs(_number(limit, "velocity", math.inf)),
            )
        )
    names = [j.name for j in joints]
    if not joints:
        raise DescriptionError("no_joints", "the URDF has no moving joints")
    if len(set(names)) != len(names):
        raise DescriptionError("duplicate_joint", f"joint names repeat: {names}")
    return Description(root.attrib.get("name", ""), tuple(joints), urdf)
