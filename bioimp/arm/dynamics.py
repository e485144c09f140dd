"""Rigid-body dynamics of any arm model with Pinocchio: gravity torques, mass matrix, frames.

For the processes that need the arm's dynamics without a physics engine (a controller sizing
itself from the mass matrix, a robot side's gravity model); checked against pybullet in
tests/bioimp/test_arm_models.py. Vectors are in the model's command order.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from bioimp.arm.models import ArmModel


class Dynamics:
    def __init__(self, model: ArmModel) -> None:
        self.model = pin.buildModelFromXML(model.urdf)
        self.data = self.model.createData()
        if self.model.nq != model.n:
            raise ValueError(f"{model.name}: Pinocchio sees {self.model.nq} joints, not {model.n}")
        self._index = np.array(
            [self.model.joints[self.model.getJointId(name)].idx_q for name in model.joints]
        )
        """Pinocchio's configuration index of each joint in command order."""

    def _q(self, q: Sequence[float] | np.ndarray) -> np.ndarray:
        out = np.empty(self.model.nq)
        out[self._index] = q
        return out

    def gravity_torques(self, q: Sequence[float] | np.ndarray) -> np.ndarray:
        """Nm, the joint torques that hold the arm static at ``q`` against gravity."""
        return pin.computeGeneralizedGravity(self.model, self.data, self._q(q))[self._index]

    def mass_matrix(self, q: Sequence[float] | np.ndarray) -> np.ndarray:
        """kg m^2, the n x n joint-space inertia matrix at ``q``."""
        upper = pin.crba(self.model, self.data, self._q(q))
        full = np.triu(upper) + np.triu(upper, 1).T  # crba fills the upper triangle only
        return full[np.ix_(self._index, self._index)]

    def frame_pose(
        self, q: Sequence[float] | np.ndarray, frame: str
    ) -> tuple[np.ndarray, np.ndarray]:
        """World position (m) and 3x3 rotation of the URDF frame (link) ``frame`` at ``q``."""
        pin.framesForwardKinematics(self.model, self.data, self._q(q))
        placement = self.data.oMf[self.model.getFrameId(frame, pin.FrameType.BODY)]
        return np.array(placement.translation), np.array(placement.rotation)
