"""The gateway's pure parts: Baxter joint names to the contract's S0..W2 order, and saturation.

No ROS and no Zenoh here, so every rule is testable in the project's own environment.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from schemas.robot import Side, joint_names


@dataclass(frozen=True, slots=True)
class ArmSample:
    """One arm's joints out of a whole-robot /robot/joint_states message, S0..W2."""

    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]


class ArmIndex:
    """Finds one arm's seven joints in /robot/joint_states by name, never by index.

    Baxter publishes every joint of the robot in one message, sorted by name (head, left arm,
    right arm, torso, sometimes the grippers), so the arm's joints are neither first nor in
    S0..W2 order. The lookup is redone only when the list of names changes.
    """

    def __init__(self, side: Side) -> None:
        self.names = joint_names(side)
        self._seen: tuple[str, ...] | None = None
        self._where: tuple[int, ...] | None = None

    def locate(self, names: Sequence[str]) -> tuple[int, ...] | None:
        """Indices of S0..W2 in ``names``; None if any arm joint is missing."""
        key = tuple(names)
        if key != self._seen:
            at = {name: i for i, name in enumerate(key)}
            found = tuple(at.get(name, -1) for name in self.names)
            self._seen = key
            self._where = None if -1 in found else found
        return self._where

    def extract(
        self,
        names: Sequence[str],
        position: Sequence[float],
        velocity: Sequence[float],
        effort: Sequence[float],
    ) -> ArmSample | str:
        """The arm's sample, or why the message cannot give one (a reject reason)."""
        where = self.locate(names)
        if where is None:
            return "missing_joint"
        n = len(names)
        if len(position) != n or len(velocity) != n or len(effort) != n:
            return "length_mismatch"
        sample = ArmSample(
            tuple(float(position[i]) for i in where),
            tuple(float(velocity[i]) for i in where),
            tuple(float(effort[i]) for i in where),
        )
        if not all(map(math.isfinite, sample.position + sample.velocity + sample.effort)):
            return "not_finite"
        return sample
