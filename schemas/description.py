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
from typing import Annotated, Final

from pydantic import Field, model_validator

from schemas.messages import Finite, Model

MODEL_NAMES: Final = ("baxter-left", "baxter-right", "baxter", "panda", "ur5")
"""The named arms of bioimp.arm.models (any PATH.urdf runs too)."""
MAX_JOINTS: Final = 32
"""Joints of one robot id (both Baxter arms are 14)."""
MAX_URDF_CHARS: Final = 48_000
"""The URDF's length cap: the whole reply must stay under codec.MAX_PAYLOAD_BYTES (64 KiB) after
JSON escaping; the largest model here (both Baxter arms) is ~25 kB."""

Name = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.\-]+$")]
Vector = Annotated[list[Finite], Field(min_length=1, max_length=MAX_JOINTS)]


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
            if not (self.velocity_max[i] > 0.0 and self.effort_max[i] > 0.0):
                raise ValueError(f"velocity_max[{i}] and effort_max[{i}] must be > 0 ({joint})")
        if sha256_of(self.urdf) != self.urdf_sha256:
            raise ValueError("urdf_sha256: does not match the sha256 of urdf")
        return self
