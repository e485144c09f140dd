"""URDF text of the arm (plus a tool) from ``bioimp.arm.figures``: primitives only, no meshes."""

from __future__ import annotations

from functools import cache

import numpy as np

from bioimp.arm.figures import JOINTS, LINKS, Inertial
from bioimp.arm.kinematics import link_frames, matrix_rpy
from bioimp.arm.tools import TOOL_BY_NAME, Tool
from schemas.robot import NEUTRAL_POSE

SAW_GRIP_OFFSET = 0.05
"""m along the hand's Z from the hand face to the saw handle's centre line."""


def _v(values: tuple[float, ...] | list[float]) -> str:
    return " ".join(repr(float(v)) for v in values)


def _inertial(inertial: Inertial) -> str:
    i = inertial
    return (
        f'<inertial><origin xyz="{_v(i.com)}" rpy="0 0 0"/><mass value="{i.mass!r}"/>'
        f'<inertia ixx="{i.ixx!r}" ixy="{i.ixy!r}" ixz="{i.ixz!r}" iyy="{i.iyy!r}" '
        f'iyz="{i.iyz!r}" izz="{i.izz!r}"/></inertial>'
    )


def _geometry(tag: str, shape: str, origin: tuple[float, float, float], colour: str = "") -> str:
    material = f'<material name="{colour}"/>' if tag == "visual" and colour else ""
    return f'<{tag}><origin xyz="{_v(origin)}" rpy="0 0 0"/><geometry>{shape}</geometry>{material}</{tag}>'


def _both(shape: str, origin: tuple[float, float, float], colour: str) -> str:
    return _geometry("collision", shape, origin) + _geometry("visual", shape, origin, colour)


def saw_mount_rpy() -> tuple[float, float, float]:
    """Hand-to-saw rotation that lays the blade (+X) horizontally along the arm's reach and its
    width (+Z) vertical when the arm is at the neutral pose."""
    frames = link_frames(NEUTRAL_POSE)
    hand_rotation = frames["left_hand"][1]
    reach = frames["left_hand"][0] - frames["left_upper_shoulder"][0]
    x = np.array([reach[0], reach[1], 0.0]) / np.hypot(reach[0], reach[1])
    z = np.array([0.0, 0.0, 1.0])
    saw_rotation = np.column_stack([x, np.cross(z, x), z])
    return matrix_rpy(hand_rotation.T @ saw_rotation)


def _tool_xml(tool: Tool) -> str:
    colour = "steel" if tool.name == "saw" else "dark"
    shapes = "".join(
        _both(
            f'<box size="{_v(b.size)}"/>',
            b.origin,
            "wood" if i == 0 and tool.name == "saw" else colour,
        )
        for i, b in enumerate(tool.boxes)
    )
    i = tool.inertia
    inertial = _inertial(Inertial(tool.mass, tool.com, *i))
    if tool.name == "saw":
        xyz, rpy = (0.0, 0.0, SAW_GRIP_OFFSET), saw_mount_rpy()
    else:
        xyz, rpy = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    return (
        f'<link name="{tool.link}">{inertial}{shapes}</link>'
        f'<joint name="left_{tool.name}_mount" type="fixed"><parent link="left_hand"/>'
        f'<child link="{tool.link}"/><origin xyz="{_v(xyz)}" rpy="{_v(rpy)}"/></joint>'
    )


@cache
def urdf_text(tool: str = "gripper") -> str:
    """The URDF of base → torso → arm mount → S0..W2 → hand (+ ``tool``: none|gripper|saw)."""
    if tool not in TOOL_BY_NAME:
        raise ValueError(f"unknown tool {tool!r}; choose one of {sorted(TOOL_BY_NAME)}")
    parts = [
        '<?xml version="1.0"?>',
        '<robot name="baxter_left_arm">',
        '<material name="grey"><color rgba="0.6 0.6 0.62 1"/></material>',
        '<material name="red"><color rgba="0.7 0.1 0.1 1"/></material>',
        '<material name="dark"><color rgba="0.15 0.15 0.15 1"/></material>',
        '<material name="steel"><color rgba="0.75 0.78 0.8 1"/></material>',
        '<material name="wood"><color rgba="0.55 0.35 0.15 1"/></material>',
    ]
    for link in LINKS:
        # The root is fixed in the world, so its inertia never enters the dynamics; a token
        # inertial keeps the importer from inventing a 1 kg default.
        inertial = link.inertial or Inertial(
            0.0001, (0.0, 0.0, 0.0), 1e-8, 0.0, 0.0, 1e-8, 0.0, 1e-8
        )
        colour = "red" if link.name in ("left_upper_elbow", "left_upper_forearm") else "grey"
        shapes = "".join(
            _both(f'<cylinder radius="{c.radius!r}" length="{c.length!r}"/>', c.origin, colour)
            for c in link.collision
        )
        if link.name == "torso":
            shapes = _both('<box size="0.3 0.35 0.8"/>', (-0.05, 0.0, 0.0), "grey")
        parts.append(f'<link name="{link.name}">{_inertial(inertial)}{shapes}</link>')
    for joint in JOINTS:
        head = (
            f'<joint name="{joint.name}" type="{"revolute" if joint.revolute else "fixed"}">'
            f'<parent link="{joint.parent}"/><child link="{joint.child}"/>'
            f'<origin xyz="{_v(joint.xyz)}" rpy="{_v(joint.rpy)}"/>'
        )
        if joint.revolute:
            head += (
                '<axis xyz="0 0 1"/>'
                f'<limit lower="{joint.lower!r}" upper="{joint.upper!r}" '
                f'velocity="{joint.velocity!r}" effort="{joint.effort!r}"/>'
                # Damping is applied explicitly by bioimp.arm (the importer would ignore it).
                '<dynamics damping="0" friction="0"/>'
            )
        parts.append(head + "</joint>")
    chosen = TOOL_BY_NAME[tool]
    if chosen is not None:
        parts.append(_tool_xml(chosen))
    parts.append("</robot>")
    return "\n".join(parts)
