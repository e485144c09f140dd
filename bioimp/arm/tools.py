"""Tools on the hand: a lumped electric gripper, and the saw of the sawing experiment.

Each tool is one rigid body fixed to ``left_hand``. Inertias are solid-body estimates computed
here from the dimensions, so every number can be traced:

gripper
    The source's electric gripper (base 0.3 kg, two 0.02 kg fingers, two 0.01 kg paddle tips)
    carries non-physical inertias (fingers and tips 0.01 kg m^2 each, ~30x the wrist's). It is
    lumped into one body of the same 0.36 kg: the base as a solid cylinder (r 0.029 m,
    length 0.1 m, axis along the hand's Y, centre 0.025 m out), each finger and tip as a solid
    box of the source's size at the source's position (fingers closed). Result: COM 0.0406 m
    along the hand's Z, principal moments 8.3e-4, 6.3e-4, 3.3e-4 kg m^2 (X, Y, Z).
saw
    A two-person crosscut saw held by its handle: a 0.12 m x 0.03 m x 0.03 m beech handle
    (0.078 kg, density 720 kg/m^3) clamped on the hand and a steel blade 0.60 m long, 0.10 m
    wide, 1.5 mm thick (7850 kg/m^3: 0.707 kg) running from the handle towards the partner:
    0.784 kg in all, COM 0.324 m out along the blade.
    The blade's long axis is the tool frame's +X, its width the tool frame's Z; the mount
    rotation (chosen in ``bioimp.arm.urdf``) lays +X horizontally along the arm's reach at the
    neutral pose, so pushing and pulling the saw works the pitch joints S1, E1, W1.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final, Literal

import numpy as np

ToolName = Literal["none", "gripper", "saw"]
TOOLS: Final = ("none", "gripper", "saw")


@dataclass(frozen=True, slots=True)
class Box:
    size: tuple[float, float, float]
    origin: tuple[float, float, float]
    mass: float


@dataclass(frozen=True, slots=True)
class Tool:
    """A rigid tool in the tool frame (which the URDF places relative to ``left_hand``)."""

    name: str
    link: str
    mass: float
    com: tuple[float, float, float]
    inertia: tuple[float, float, float, float, float, float]
    """ixx ixy ixz iyy iyz izz about the COM, kg m^2."""
    boxes: tuple[Box, ...]
    """Collision/visual shapes (the saw's) or solid parts (the gripper's)."""


def _box_inertia(size: tuple[float, float, float], mass: float) -> np.ndarray:
    a, b, c = size
    return np.diag([b * b + c * c, a * a + c * c, a * a + b * b]) * mass / 12.0


def _cylinder_inertia(radius: float, length: float, mass: float, axis: int) -> np.ndarray:
    radial = mass * (3 * radius * radius + length * length) / 12.0
    moments = [radial, radial, radial]
    moments[axis] = mass * radius * radius / 2.0
    return np.diag(moments)


def _lump(
    parts: list[tuple[float, np.ndarray, np.ndarray]],
) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, position, inertia about own COM) parts -> total mass, COM, inertia about COM."""
    mass = float(sum(m for m, _, _ in parts))
    com = np.sum([m * p for m, p, _ in parts], axis=0) / mass
    inertia = np.zeros((3, 3))
    for m, p, i in parts:
        d = p - com
        inertia += i + m * (float(d @ d) * np.eye(3) - np.outer(d, d))
    return mass, com, inertia


def _tool(
    name: str, link: str, parts: list[tuple[float, np.ndarray, np.ndarray]], boxes: tuple[Box, ...]
) -> Tool:
    mass, com, i = _lump(parts)
    return Tool(
        name,
        link,
        round(mass, 6),
        (float(com[0]), float(com[1]), float(com[2])),
        (
            float(i[0, 0]),
            float(i[0, 1]),
            float(i[0, 2]),
            float(i[1, 1]),
            float(i[1, 2]),
            float(i[2, 2]),
        ),
        boxes,
    )


def _gripper() -> Tool:
    base_z = 0.025  # left_gripper_base origin on the hand
    finger_z = base_z + 0.02
    tip_z = finger_z + 0.1127
    fingers = (
        Box((0.01, 0.0135, 0.1127), (0.0, 0.01725 - 0.0015, finger_z + 0.0615), 0.02),
        Box((0.01, 0.0135, 0.1127), (0.0, -0.01725 + 0.0015, finger_z + 0.0615), 0.02),
        Box((0.042, 0.0065, 0.037), (0.0, 0.01725 - 0.0015 - 0.0045, tip_z - 0.015), 0.01),
        Box((0.042, 0.0065, 0.037), (0.0, -0.01725 + 0.0015 + 0.0045, tip_z - 0.015), 0.01),
    )
    parts = [(0.3, np.array([0.0, 0.0, base_z]), _cylinder_inertia(0.029, 0.1, 0.3, axis=1))]
    parts += [(b.mass, np.array(b.origin), _box_inertia(b.size, b.mass)) for b in fingers]
    shapes = (Box((0.058, 0.1, 0.058), (0.0, 0.0, base_z), 0.3), *fingers)
    return _tool("gripper", "left_gripper", parts, shapes)


SAW_BLADE_LENGTH: Final = 0.60
SAW_BLADE_WIDTH: Final = 0.10
SAW_BLADE_START: Final = 0.06
"""m along tool +X from the hand axis to the blade's near end (half the handle's length)."""


def _saw() -> Tool:
    handle = Box((0.12, 0.03, 0.03), (0.0, 0.0, 0.0), 0.12 * 0.03 * 0.03 * 720.0)
    blade_mass = SAW_BLADE_LENGTH * SAW_BLADE_WIDTH * 0.0015 * 7850.0
    blade = Box(
        (SAW_BLADE_LENGTH, 0.0015, SAW_BLADE_WIDTH),
        (SAW_BLADE_START + SAW_BLADE_LENGTH / 2, 0.0, 0.0),
        blade_mass,
    )
    parts = [(b.mass, np.array(b.origin), _box_inertia(b.size, b.mass)) for b in (handle, blade)]
    return _tool("saw", "saw", parts, (handle, blade))


GRIPPER: Final = _gripper()
SAW: Final = _saw()
TOOL_BY_NAME: Final[dict[str, Tool | None]] = {"none": None, "gripper": GRIPPER, "saw": SAW}
