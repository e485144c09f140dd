"""Arm models by name: the URDF a simulator and a dynamics library load, and its description.

``model(name)`` for ``baxter-left``, ``baxter-right``, ``baxter`` (both arms), ``panda``, ``ur5``
or a path ending in ``.urdf``. ``baxter-left`` is the project's own figures (``bioimp.arm.urdf``,
with a tool), the reference the paper's results were reproduced on; the others come from the
``example-robot-data`` package, which ships the URDFs offline.

Every URDF is reduced to what dynamics need, and both engines load that same text:
- only the root-to-arm chain and what the arm joints carry are kept (Baxter's head, screen,
  sonar and pedestal go; so does its stock gripper, whose finger inertias are not physical:
  bioimp.arm.tools); every joint that is not an arm joint is made fixed (Baxter's head pan,
  the Panda's fingers), so the movable joints are exactly the arm's;
- ``visual``/``collision`` elements (meshes behind package:// paths), transmissions and gazebo
  tags are dropped: no mesh is resolved, the arm has no collision shapes;
- a link without an inertial gets a token 0.1 g one (pybullet would invent 1 kg, Pinocchio 0).
"""

from __future__ import annotations

import importlib.metadata
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Final

from bioimp.arm.figures import ARM_JOINTS
from bioimp.arm.tools import TOOL_BY_NAME
from bioimp.arm.urdf import ModelVariant, urdf_text
from schemas.description import MODEL_NAMES, RobotDescription, sha256_of
from schemas.robot import JOINT_INERTIA_MIN, JOINT_SUFFIXES, NEUTRAL_POSE

MODELS: Final = MODEL_NAMES
MOVABLE: Final = ("revolute", "continuous", "prismatic", "floating", "planar")
TOKEN_INERTIAL: Final = (
    '<inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.0001"/>'
    '<inertia ixx="1e-08" ixy="0" ixz="0" iyy="1e-08" iyz="0" izz="1e-08"/></inertial>'
)

PANDA_READY: Final = (0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398)
"""rad, franka_ros's "ready" posture."""
UR5_BENT: Final = (0.0, -1.2, 1.5, -1.9, -1.570796, 0.0)
"""rad, elbow bent, forearm forward, tool down: gravity loads the shoulder and the elbow."""


@dataclass(frozen=True, slots=True)
class ArmModel:
    """One arm (or both): joint vectors are in ``joints`` order, the command order."""

    name: str
    urdf: str
    joints: tuple[str, ...]
    position_min: tuple[float, ...]
    position_max: tuple[float, ...]
    velocity_max: tuple[float, ...]
    """rad/s"""
    effort_max: tuple[float, ...]
    """Nm, the hard caps."""
    damping: tuple[float, ...]
    """Nm s/rad, the URDF's joint damping (applied by the simulator as a passive torque)."""
    default_posture: tuple[float, ...]
    tool_frame: str | None

    @property
    def n(self) -> int:
        return len(self.joints)

    def description(self, gravity_compensated: bool = True) -> RobotDescription:
        return RobotDescription(
            inertia_min=list(inertia_min(self)),
            model=self.name,
            joint_names=list(self.joints),
            n=self.n,
            position_min=list(self.position_min),
            position_max=list(self.position_max),
            velocity_max=list(self.velocity_max),
            effort_max=list(self.effort_max),
            default_posture=list(self.default_posture),
            gravity_compensated=gravity_compensated,
            tool_frame=self.tool_frame,
            urdf=self.urdf,
            urdf_sha256=sha256_of(self.urdf),
        )


INERTIA_POSTURES: Final = 2000
INERTIA_MARGIN: Final = 0.9
"""The sampled minimum is rounded 10 % down: 2 000 postures do not find the very least."""


def inertia_min(arm: ArmModel) -> tuple[float, ...]:
    """The smallest inertia each joint's torque can meet, kg m^2: min over postures of
    1 / (M^-1)_ii (the joint moving with the others free). Baxter's arms keep the project's
    figures (schemas.robot.JOINT_INERTIA_MIN: 20 000 postures, with its gripper, checked in
    tests/bioimp/test_arm.py); any other arm is sampled here, seeded, within its joint range."""
    if arm.name in ("baxter-left", "baxter-right"):
        return JOINT_INERTIA_MIN
    if arm.name == "baxter":
        return JOINT_INERTIA_MIN * 2
    return _sampled_inertia_min(arm)


@cache
def _sampled_inertia_min(arm: ArmModel) -> tuple[float, ...]:
    import numpy as np

    from bioimp.arm.dynamics import Dynamics  # pinocchio: only when an arm is described

    dynamics = Dynamics(arm)
    rng = np.random.default_rng(0)
    low, high = np.array(arm.position_min), np.array(arm.position_max)
    least = np.full(arm.n, np.inf)
    for q in rng.uniform(low, high, (INERTIA_POSTURES, arm.n)):
        least = np.minimum(least, 1.0 / np.diag(np.linalg.inv(dynamics.mass_matrix(q))))
    return tuple(float(f"{x * INERTIA_MARGIN:.3g}") for x in least)


def robots_dir() -> Path:
    """example-robot-data's ``robots`` folder (the package installs data only, no module)."""
    for file in importlib.metadata.files("example-robot-data") or ():
        parts = file.parts
        if "robots" in parts and parts[-1].endswith(".urdf"):
            path = Path(str(file.locate()))
            return path.parents[len(parts) - parts.index("robots") - 2]
    raise FileNotFoundError("example-robot-data ships no URDF here")


def _end(joint: ET.Element, tag: str) -> str:
    """The link a joint's ``parent`` or ``child`` names."""
    element = joint.find(tag)
    link = None if element is None else element.get("link")
    if link is None:
        raise ValueError(f"joint {joint.get('name')} names no {tag} link")
    return link


def reduce(text: str, arm_joints: tuple[str, ...], drop: tuple[str, ...] = ()) -> str:
    """The URDF ``text`` reduced to the root-to-arm chains and what the arm joints carry (less
    the subtrees below the joints in ``drop``), other joints fixed, no meshes (module doc)."""
    robot = ET.fromstring(text)
    joints = {j.get("name"): j for j in robot.findall("joint")}
    missing = [name for name in arm_joints if name not in joints]
    if missing:
        raise ValueError(f"the URDF has no joint {missing}")
    parent_joint = {_end(j, "child"): j for j in joints.values()}
    children: dict[str, list[ET.Element]] = {}
    for j in joints.values():
        children.setdefault(_end(j, "parent"), []).append(j)
    keep: set[str] = set()
    for name in arm_joints:
        link: str | None = _end(joints[name], "parent")
        while link is not None and link not in keep:  # up to the root
            keep.add(link)
            up = parent_joint.get(link)
            link = None if up is None else _end(up, "parent")
        below = [joints[name]]
        while below:  # everything the arm joint carries
            j = below.pop()
            if j.get("name") in drop:
                continue
            child = _end(j, "child")
            keep.add(child)
            below.extend(children.get(child, []))
    out = ET.Element("robot", name=robot.get("name", "arm"))
    for element in robot.findall("link"):
        if element.get("name") not in keep:
            continue
        reduced = ET.SubElement(out, "link", name=element.get("name", ""))
        inertial = element.find("inertial")
        reduced.append(inertial if inertial is not None else ET.fromstring(TOKEN_INERTIAL))
    for joint in robot.findall("joint"):
        if _end(joint, "child") not in keep or _end(joint, "parent") not in keep:
            continue
        if joint.get("name") not in arm_joints and joint.get("type") in MOVABLE:
            joint.set("type", "fixed")
        out.append(joint)
    for element in out.iter():
        element.text = element.tail = None
    # One element a line: pybullet's URDF reader mangles some files written as one long line.
    ET.indent(out, space="")
    return ET.tostring(out, encoding="unicode")


def _joint_figures(urdf: str, arm_joints: tuple[str, ...]) -> dict[str, tuple[float, ...]]:
    """Limits and damping of ``arm_joints`` from the URDF, refusing joints without limits."""
    joints = {j.get("name"): j for j in ET.fromstring(urdf).findall("joint")}
    rows = []
    for name in arm_joints:
        j = joints[name]
        limit, dynamics = j.find("limit"), j.find("dynamics")
        if j.get("type") != "revolute" or limit is None:
            raise ValueError(f"joint {name} must be revolute with a <limit> (an arm joint)")
        row = [float(limit.get(k, "nan")) for k in ("lower", "upper", "velocity", "effort")]
        if not (row[0] < row[1] and row[2] > 0 and row[3] > 0):
            raise ValueError(f"joint {name}: limits {row} need lower < upper, velocity, effort > 0")
        row.append(0.0 if dynamics is None else float(dynamics.get("damping", "0")))
        rows.append(row)
    columns = ("position_min", "position_max", "velocity_max", "effort_max", "damping")
    return {c: tuple(r[i] for r in rows) for i, c in enumerate(columns)}


def from_urdf(
    name: str,
    text: str,
    arm_joints: tuple[str, ...] | None = None,
    default_posture: tuple[float, ...] | None = None,
    tool_frame: str | None = None,
    drop: tuple[str, ...] = (),
) -> ArmModel:
    """An arm from URDF text; ``arm_joints`` default: every revolute joint, in file order;
    ``default_posture`` default: 0 clipped into each joint's range."""
    if arm_joints is None:
        arm_joints = tuple(
            str(j.get("name"))
            for j in ET.fromstring(text).findall("joint")
            if j.get("type") == "revolute"
        )
        if not arm_joints:
            raise ValueError(f"{name}: the URDF has no revolute joint")
    urdf = reduce(text, arm_joints, drop)
    figures = _joint_figures(urdf, arm_joints)
    if default_posture is None:
        default_posture = tuple(
            min(max(0.0, lo), hi)
            for lo, hi in zip(figures["position_min"], figures["position_max"], strict=True)
        )
    return ArmModel(
        name, urdf, arm_joints, default_posture=default_posture, tool_frame=tool_frame, **figures
    )


def baxter_joints(side: str) -> tuple[str, ...]:
    return tuple(f"{side}_{suffix}" for suffix in JOINT_SUFFIXES)


def figures_model(tool: str = "gripper", variant: ModelVariant | None = None) -> ArmModel:
    """``baxter-left`` from the project's figures with ``tool`` (none|gripper|saw) on the hand."""
    return ArmModel(
        "baxter-left",
        urdf_text(tool, variant),
        tuple(j.name for j in ARM_JOINTS),
        tuple(float(j.lower) for j in ARM_JOINTS),  # type: ignore[arg-type]
        tuple(float(j.upper) for j in ARM_JOINTS),  # type: ignore[arg-type]
        tuple(float(j.velocity) for j in ARM_JOINTS),  # type: ignore[arg-type]
        tuple(float(j.effort) for j in ARM_JOINTS),  # type: ignore[arg-type]
        tuple(float(j.damping) for j in ARM_JOINTS),  # type: ignore[arg-type]
        NEUTRAL_POSE,
        "left_hand" if TOOL_BY_NAME[tool] is None else TOOL_BY_NAME[tool].link,  # type: ignore[union-attr]
    )


@cache
def model(name: str) -> ArmModel:
    """The arm called ``name`` (one of MODELS) or loaded from a ``.urdf`` path."""
    if name == "baxter-left":
        return figures_model()
    if name.endswith(".urdf"):
        path = Path(name)
        return from_urdf(path.stem, path.read_text())
    robots = robots_dir()
    if name in ("baxter-right", "baxter"):
        text = (robots / "baxter_description/urdf/baxter.urdf").read_text()
        sides = ("right",) if name == "baxter-right" else ("left", "right")
        joints = tuple(j for side in sides for j in baxter_joints(side))
        drop = tuple(f"{side}_gripper_base_joint" for side in sides)
        tool = "right_hand_link" if name == "baxter-right" else None
        return from_urdf(name, text, joints, NEUTRAL_POSE * len(sides), tool, drop)
    if name == "panda":
        text = (robots / "panda_description/urdf/panda.urdf").read_text()
        joints = tuple(f"panda_joint{i}" for i in range(1, 8))
        return from_urdf(name, text, joints, PANDA_READY, "panda_hand_tcp")
    if name == "ur5":
        text = (robots / "ur_description/urdf/ur5_robot.urdf").read_text()
        joints = (
            "shoulder_pan_joint",
            "shoulder_lift_joint",
            "elbow_joint",
            "wrist_1_joint",
            "wrist_2_joint",
            "wrist_3_joint",
        )
        return from_urdf(name, text, joints, UR5_BENT, "tool0")
    raise ValueError(f"unknown arm model {name!r}; choose one of {MODELS} or a PATH.urdf")
