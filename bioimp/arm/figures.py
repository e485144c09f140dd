"""Baxter left-arm figures: Rethink's baxter_description values (SDK 1.2.0), typed out as data.

Frames follow URDF conventions: a joint origin is the child frame's pose in the parent frame at
q = 0 (``rpy`` fixed-axis roll-pitch-yaw), every arm joint turns about its local +Z, and each
inertia tensor is about the link's centre of mass in axes parallel to the link frame.
Collision primitives are the cylinders of the source description; where the source hangs a
segment's cylinder on a massless side frame (upper elbow, upper forearm) it is carried here by
the moving link itself, so the model has no placeholder links.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

HALF_PI: Final = 1.57079632679
"""The source writes pi/2 as this literal."""


@dataclass(frozen=True, slots=True)
class Inertial:
    mass: float
    com: tuple[float, float, float]
    ixx: float
    ixy: float
    ixz: float
    iyy: float
    iyz: float
    izz: float


@dataclass(frozen=True, slots=True)
class Cylinder:
    """A collision cylinder along the link's local Z, centred at ``origin``."""

    radius: float
    length: float
    origin: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Link:
    name: str
    inertial: Inertial | None
    collision: tuple[Cylinder, ...] = ()


@dataclass(frozen=True, slots=True)
class Joint:
    name: str
    parent: str
    child: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    lower: float | None = None
    upper: float | None = None
    velocity: float | None = None
    effort: float | None = None
    damping: float | None = None

    @property
    def revolute(self) -> bool:
        return self.lower is not None


LINKS: Final = (
    Link("base", None),
    Link(
        "torso",
        Inertial(
            35.336455, (0.0, 0.0, 0.0), 1.849155, -0.000354, -0.154188, 1.662671, 0.003292, 0.802239
        ),
    ),
    Link("left_arm_mount", Inertial(0.0001, (0.0, 0.0, 0.0), 1e-08, 0.0, 0.0, 1e-08, 0.0, 1e-08)),
    Link(
        "left_upper_shoulder",
        Inertial(
            5.70044,
            (0.01783, 0.00086, 0.19127),
            0.04709102262,
            0.00012787556,
            0.00614870039,
            0.03766976455,
            0.00078086899,
            0.03595988478,
        ),
        (Cylinder(0.06, 0.2722, (0.0, 0.0, 0.1361)),),
    ),
    Link(
        "left_lower_shoulder",
        Inertial(
            3.22698,
            (0.06845, 0.00269, -0.00529),
            0.01175209419,
            -0.00030096398,
            0.00207675762,
            0.0278859752,
            -0.00018821993,
            0.02078749298,
        ),
        (Cylinder(0.06, 0.12, (0.0, 0.0, 0.0)),),
    ),
    Link(
        "left_upper_elbow",
        Inertial(
            4.31272,
            (-0.00276, 0.00132, 0.18086),
            0.02661733557,
            0.00029270634,
            0.00392189887,
            0.02844355207,
            0.0010838933,
            0.01248008322,
        ),
        # The second cylinder is the source's left_upper_elbow_visual segment (0.107 m out on
        # the lower shoulder, i.e. 0.005 m beyond E0's origin along this link's Z).
        (Cylinder(0.06, 0.107, (0.0, 0.0, -0.0535)), Cylinder(0.06, 0.273, (0.0, 0.0, 0.1415))),
    ),
    Link(
        "left_lower_elbow",
        Inertial(
            2.07206,
            (0.02611, 0.00159, -0.01117),
            0.00711582686,
            0.00036036173,
            0.0007459496,
            0.01318227876,
            -0.00019663418,
            0.00926852064,
        ),
        (Cylinder(0.06, 0.1, (0.0, 0.0, 0.0)),),
    ),
    Link(
        "left_upper_forearm",
        Inertial(
            2.24665,
            (-0.00168, 0.0046, 0.13952),
            0.01667742825,
            0.00018403705,
            0.00018657629,
            0.01675457264,
            -0.00064732352,
            0.0037463115,
        ),
        # Second cylinder: the source's left_upper_forearm_visual (0.088 m out on the lower
        # elbow, 0.01559 m short of W0's origin along this link's Z).
        (Cylinder(0.06, 0.088, (0.0, 0.0, -0.044)), Cylinder(0.06, 0.272, (0.0, 0.0, 0.12041))),
    ),
    Link(
        "left_lower_forearm",
        Inertial(
            1.60979,
            (0.06041, 0.00697, 0.006),
            0.00387607152,
            -0.00044384784,
            -0.00021115038,
            0.00700537914,
            0.00015348067,
            0.0055275524,
        ),
        (Cylinder(0.06, 0.1, (0.0, 0.0, 0.0)),),
    ),
    Link(
        "left_wrist",
        Inertial(
            0.35093,
            (0.00198, 0.00125, 0.01855),
            0.00025289155,
            5.75311e-06,
            -1.59345e-06,
            0.0002688601,
            -5.19818e-06,
            0.0003074118,
        ),
        (Cylinder(0.06, 0.165, (0.0, 0.0, 0.0)),),
    ),
    Link(
        "left_hand",
        Inertial(
            0.19125,
            (0.01093, 0.00042, -0.01532),
            0.00017588,
            1.47073e-06,
            2.43633e-05,
            0.00021166377,
            1.72689e-06,
            0.00023745397,
        ),
        (Cylinder(0.04, 0.0464, (0.0, 0.0, -0.0232)),),
    ),
)

_ARM_DAMPING: Final = 0.7
"""Nm s/rad, the source's <dynamics damping> for every arm joint (a simulation value)."""

JOINTS: Final = (
    Joint("torso_t0", "base", "torso", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
    Joint(
        "left_torso_arm_mount",
        "torso",
        "left_arm_mount",
        (0.024645, 0.219645, 0.118588),
        (0.0, 0.0, 0.7854),
    ),
    Joint(
        "left_s0",
        "left_arm_mount",
        "left_upper_shoulder",
        (0.055695, 0.0, 0.011038),
        (0.0, 0.0, 0.0),
        -1.70167993878,
        1.70167993878,
        1.5,
        50.0,
        _ARM_DAMPING,
    ),
    Joint(
        "left_s1",
        "left_upper_shoulder",
        "left_lower_shoulder",
        (0.069, 0.0, 0.27035),
        (-HALF_PI, 0.0, 0.0),
        -2.147,
        1.047,
        1.5,
        50.0,
        _ARM_DAMPING,
    ),
    Joint(
        "left_e0",
        "left_lower_shoulder",
        "left_upper_elbow",
        (0.102, 0.0, 0.0),
        (HALF_PI, 0.0, HALF_PI),
        -3.05417993878,
        3.05417993878,
        1.5,
        50.0,
        _ARM_DAMPING,
    ),
    Joint(
        "left_e1",
        "left_upper_elbow",
        "left_lower_elbow",
        (0.069, 0.0, 0.26242),
        (-HALF_PI, -HALF_PI, 0.0),
        -0.05,
        2.618,
        1.5,
        50.0,
        _ARM_DAMPING,
    ),
    Joint(
        "left_w0",
        "left_lower_elbow",
        "left_upper_forearm",
        (0.10359, 0.0, 0.0),
        (HALF_PI, 0.0, HALF_PI),
        -3.059,
        3.059,
        4.0,
        15.0,
        _ARM_DAMPING,
    ),
    Joint(
        "left_w1",
        "left_upper_forearm",
        "left_lower_forearm",
        (0.01, 0.0, 0.2707),
        (-HALF_PI, -HALF_PI, 0.0),
        -HALF_PI,
        2.094,
        4.0,
        15.0,
        _ARM_DAMPING,
    ),
    Joint(
        "left_w2",
        "left_lower_forearm",
        "left_wrist",
        (0.115975, 0.0, 0.0),
        (HALF_PI, 0.0, HALF_PI),
        -3.059,
        3.059,
        4.0,
        15.0,
        _ARM_DAMPING,
    ),
    Joint("left_hand", "left_wrist", "left_hand", (0.0, 0.0, 0.11355), (0.0, 0.0, 0.0)),
)

ARM_JOINTS: Final = tuple(j for j in JOINTS if j.revolute)
"""The seven actuated joints, S0..W2."""
MOVING_LINKS: Final = tuple(link.name for link in LINKS[3:])
"""Links carried by the arm joints (upper shoulder .. hand), without a tool."""
MOVING_MASS: Final = sum(link.inertial.mass for link in LINKS[3:] if link.inertial is not None)
"""kg, upper shoulder to hand: 19.71082."""
