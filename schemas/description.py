"""The robot describes itself: ``bioimp/{robot}/description`` (a queryable the robot side answers).

Everything a controller needs to size and check itself for an arm of any joint count: the joint
names in command order (every length-n vector of that robot follows it), the limits, the default
posture, whether the robot side adds gravity, and the URDF the robot side runs.

The URDF travels inline, with its sha256: the robot side's URDFs are stripped of meshes
(``bioimp.arm.models``: dynamics need inertials, not meshes) and are 3-25 kB, so one reply
carries everything without a second fetch key; the hash lets a receiver notice a changed
description (a controller faults rather than mis-command) by comparing 64 characters.
"""

from __future__ import annotations

import hashlib
from typing import Annotated, Any, Final

from pydantic import AfterValidator, Field, ValidationError, model_validator

from schemas.messages import Finite, Gains, Model, SafetyLimits, invalid
from schemas.robot import EFFORT_RATE_HARD_CAP, MAX_JOINTS

MODEL_NAMES: Final = ("baxter-left", "baxter-right", "baxter", "panda", "ur5")
"""The named arms of bioimp.arm.models (any PATH.urdf runs too)."""
BAXTER_ARMS: Final = ("baxter-left", "baxter-right")
"""Baxter's arms: one simulated Baxter serves them, both at once, under robot ids of the same
names (``bioimp sim|up --robots baxter-left,baxter-right``)."""
MAX_URDF_CHARS: Final = 48_000
"""The URDF's length cap: the whole reply must stay under codec.MAX_PAYLOAD_BYTES (64 KiB) after
JSON escaping; the largest model here (both Baxter arms) is ~25 kB."""

Name = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.\-]+$")]
Vector = Annotated[list[Finite], Field(min_length=1, max_length=MAX_JOINTS)]


def baxter_arms(text: str) -> str:
    """``--robots``' comma list: Baxter arms (BAXTER_ARMS), each once, in the order given;
    normalised (no spaces)."""
    arms = tuple(arm.strip() for arm in text.split(","))
    if not set(arms) <= set(BAXTER_ARMS) or len(set(arms)) != len(arms):
        raise ValueError(f"{text!r}: a comma list of {', '.join(BAXTER_ARMS)}, each once")
    return ",".join(arms)


BaxterArms = Annotated[str, AfterValidator(baxter_arms)]
"""A settings field naming Baxter arms (``--robots``), checked by ``baxter_arms``."""


def sha256_of(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


class RobotDescription(Model):
    model: Name = Field(
        description="Model name: baxter-left, baxter-right, baxter, panda, ur5, ..."
    )
    joint_names: Annotated[list[Name], Field(min_length=1, max_length=MAX_JOINTS)] = Field(
        description="The actuated joints in command order: every per-joint vector of this robot."
    )
    n: int = Field(ge=1, le=MAX_JOINTS, description="Joint count: the length of every vector.")
    position_min: Vector = Field(description="Lower joint angle per joint, rad.")
    position_max: Vector = Field(description="Upper joint angle per joint, rad.")
    velocity_max: Vector = Field(description="Joint speed limit per joint, rad/s (> 0).")
    effort_max: Vector = Field(description="Hard torque cap per joint, Nm (> 0).")
    default_posture: Vector = Field(description="Where the arm starts and rests, rad.")
    gravity_compensated: bool = Field(
        description="True when the robot side adds its own gravity torque to every command."
    )
    tool_frame: Name | None = Field(
        default=None, description="The URDF link of the tool (or flange) frame; null: none defined."
    )
    inertia_min: Vector | None = Field(
        default=None,
        description="The smallest inertia each joint's torque can meet, kg m^2 (over the "
        "arm's postures): the stability guard's I (schemas.stability); null: unknown.",
    )
    urdf: str = Field(
        min_length=1, max_length=MAX_URDF_CHARS, description="The URDF the robot side runs."
    )
    urdf_sha256: str = Field(
        pattern=r"^[0-9a-f]{64}$", description="sha256 of the URDF text (UTF-8), lower-case hex."
    )

    @model_validator(mode="after")
    def _consistent(self) -> RobotDescription:
        vectors: dict[str, list[float] | list[str]] = {
            "joint_names": self.joint_names,
            "position_min": self.position_min,
            "position_max": self.position_max,
            "velocity_max": self.velocity_max,
            "effort_max": self.effort_max,
            "default_posture": self.default_posture,
            **({"inertia_min": self.inertia_min} if self.inertia_min is not None else {}),
        }
        for name, vector in vectors.items():
            if len(vector) != self.n:
                raise ValueError(f"{name}: {len(vector)} values for n={self.n} joints")
        if len(set(self.joint_names)) != self.n:
            raise ValueError(f"joint_names: names repeat in {self.joint_names}")
        for i, joint in enumerate(self.joint_names):
            lo, hi, q = self.position_min[i], self.position_max[i], self.default_posture[i]
            if not lo < hi:
                raise ValueError(
                    f"position_min[{i}]={lo} must be below position_max={hi} ({joint})"
                )
            if not lo <= q <= hi:
                raise ValueError(f"default_posture[{i}]={q} outside [{lo}, {hi}] ({joint})")
            if self.inertia_min is not None and not self.inertia_min[i] > 0.0:
                raise ValueError(f"inertia_min[{i}] must be > 0 ({joint})")
            if not (self.velocity_max[i] > 0.0 and self.effort_max[i] > 0.0):
                raise ValueError(f"velocity_max[{i}] and effort_max[{i}] must be > 0 ({joint})")
        if sha256_of(self.urdf) != self.urdf_sha256:
            raise ValueError("urdf_sha256: does not match the sha256 of urdf")
        return self

    def limits(self, **fields: Any) -> SafetyLimits:
        """This arm's own limits, where every side starts: its effort, speed and joint-range
        caps and the contract's effort-rate cap (``fields`` override, e.g. timeouts)."""
        return SafetyLimits(
            effort_max=list(self.effort_max),
            effort_rate_max=[EFFORT_RATE_HARD_CAP] * self.n,
            position_min=list(self.position_min),
            position_max=list(self.position_max),
            velocity_max=list(self.velocity_max),
            **fields,
        )

    def check_limits(self, limits: SafetyLimits) -> ValidationError | None:
        """Why ``limits`` cannot be put in force on this arm (the first broken rule, located at
        its field), or None: n values each, within the arm's caps and joint range."""
        if limits.n != self.n:
            return invalid(
                "SafetyLimits", ("effort_max",), limits.effort_max,
                f"{limits.n} values per limit for robot {self.model}'s {self.n} joints",
            )  # fmt: skip
        for i, joint in enumerate(self.joint_names):
            caps = (
                ("effort_max", limits.effort_max[i], self.effort_max[i], "Nm"),
                ("velocity_max", limits.velocity_max[i], self.velocity_max[i], "rad/s"),
            )
            for name, value, cap, unit in caps:
                if value > cap:
                    return invalid(
                        "SafetyLimits", (name, i), value,
                        f"{name}[{i}]={value} exceeds {joint}'s {cap} {unit}",
                    )  # fmt: skip
            lo, hi = limits.position_min[i], limits.position_max[i]
            if not self.position_min[i] <= lo < hi <= self.position_max[i]:
                return invalid(
                    "SafetyLimits", ("position_min", i), lo,
                    f"position_min[{i}]={lo}, position_max[{i}]={hi} must satisfy "
                    f"{self.position_min[i]} <= min < max <= {self.position_max[i]} rad "
                    f"for joint {joint}",
                )  # fmt: skip
        return None

    def fit_gains(self, gains: Gains) -> Gains | ValidationError:
        """``gains`` for this arm: every per-joint vector n long (one value repeated), q0
        within the joint range; or the first broken rule, located at its field."""
        try:
            fitted = gains.for_joints(self.n)
        except ValidationError as exc:
            return exc
        for i, q in enumerate(fitted.q_desired or ()):
            if not self.position_min[i] <= q <= self.position_max[i]:
                return invalid(
                    "Gains", ("q_desired", i), q,
                    f"q_desired[{i}]={q} is outside joint {self.joint_names[i]}'s limits "
                    f"[{self.position_min[i]}, {self.position_max[i]}] rad",
                )  # fmt: skip
        return fitted
