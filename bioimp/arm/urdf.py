"""URDF text of the arm (plus a tool) from ``bioimp.arm.figures``: primitives only, no meshes."""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cache

import numpy as np

from bioimp.arm.figures import ARM_JOINTS, JOINTS, LINKS, Inertial
from bioimp.arm.kinematics import link_frames, matrix_rpy
from bioimp.arm.tools import TOOL_BY_NAME, Tool
from schemas.robot import NEUTRAL_POSE

SAW_GRIP_OFFSET = 0.05
"""m along the hand's Z from the hand face to the saw handle's centre line."""


@dataclass(frozen=True, slots=True)
class ModelVariant:
    """A non-ideal version of the figures (docs/robot_sim.md, "The non-ideal arm").

    ``armature``: kg m^2 per arm joint S0..W2, a massless rotor disc coaxial with the joint on
    its child link (the reflected rotor inertia N^2 J_m: +J about the axis, +J/2 about the two
    others, so the tensor stays physical). ``mass_scale``: a factor per link name (links and
    tool) on mass and inertia; ``com_offset``: m per link name, added to its COM.
    ``point_masses``: (link name, kg, (x, y, z) in the link frame) lumped into that link.
    """

    armature: tuple[float, ...] = ()
    mass_scale: tuple[tuple[str, float], ...] = ()
    com_offset: tuple[tuple[str, tuple[float, float, float]], ...] = ()
    point_masses: tuple[tuple[str, float, tuple[float, float, float]], ...] = ()


def _varied(name: str, inertial: Inertial, variant: ModelVariant | None) -> Inertial:
    """``inertial`` of link ``name`` with ``variant``'s changes (itself when there are none)."""
    if variant is None:
        return inertial
    i = inertial
    scale = dict(variant.mass_scale).get(name)
    if scale is not None:
        i = Inertial(
            i.mass * scale, i.com, *(x * scale for x in (i.ixx, i.ixy, i.ixz, i.iyy, i.iyz, i.izz))
        )
    offset = dict(variant.com_offset).get(name)
    if offset is not None:
        i = replace(i, com=tuple(float(c + o) for c, o in zip(i.com, offset, strict=True)))  # type: ignore[arg-type]
    tensor = np.array([[i.ixx, i.ixy, i.ixz], [i.ixy, i.iyy, i.iyz], [i.ixz, i.iyz, i.izz]])
    mass, com = i.mass, np.array(i.com)
    for link, m, point in variant.point_masses:
        if link != name:
            continue
        p = np.array(point)
        total = mass + m
        new_com = (mass * com + m * p) / total
        # Parallel axis: both parts' inertia about the combined COM.
        for part_mass, at in ((mass, com), (m, p)):
            d = at - new_com
            tensor = tensor + part_mass * (float(d @ d) * np.eye(3) - np.outer(d, d))
        mass, com = total, new_com
    joint = next((k for k, j in enumerate(ARM_JOINTS) if j.child == name), None)
    if joint is not None and joint < len(variant.armature):
        j = variant.armature[joint]
        tensor = tensor + np.diag((0.5 * j, 0.5 * j, j))  # the child frame's z is the joint axis
    return Inertial(
        float(mass),
        (float(com[0]), float(com[1]), float(com[2])),
        float(tensor[0, 0]),
        float(tensor[0, 1]),
        float(tensor[0, 2]),
        float(tensor[1, 1]),
        float(tensor[1, 2]),
        float(tensor[2, 2]),
    )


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


def _tool_xml(tool: Tool, variant: ModelVariant | None = None) -> str:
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
    inertial = _inertial(_varied(tool.link, Inertial(tool.mass, tool.com, *i), variant))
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
def urdf_text(tool: str = "gripper", variant: ModelVariant | None = None) -> str:
    """The URDF of base → torso → arm mount → S0..W2 → hand (+ ``tool``: none|gripper|saw),
    with ``variant``'s changes to the figures (None: the figures as they are)."""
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
        if link.inertial is not None:
            inertial = _varied(link.name, inertial, variant)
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
        parts.append(_tool_xml(chosen, variant))
    parts.append("</robot>")
    return "\n".join(parts)
