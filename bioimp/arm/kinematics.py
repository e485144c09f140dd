"""Forward kinematics of the figures in numpy: used to lay out tools and scenes, and to check
the pybullet model against an independent computation."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from bioimp.arm.figures import JOINTS


def rpy_matrix(rpy: Sequence[float]) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def matrix_rpy(rotation: np.ndarray) -> tuple[float, float, float]:
    """Inverse of ``rpy_matrix`` (pitch away from +-pi/2)."""
    pitch = float(np.arcsin(-np.clip(rotation[2, 0], -1.0, 1.0)))
    roll = float(np.arctan2(rotation[2, 1], rotation[2, 2]))
    yaw = float(np.arctan2(rotation[1, 0], rotation[0, 0]))
    return roll, pitch, yaw


def link_frames(q: Sequence[float]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """World (base) pose (position, rotation) of every link frame for arm angles ``q`` S0..W2."""
    frames = {"base": (np.zeros(3), np.eye(3))}
    angles = iter(q)
    for joint in JOINTS:
        p, r = frames[joint.parent]
        rotation = rpy_matrix(joint.rpy)
        if joint.revolute:
            a = next(angles)
            rotation = rotation @ np.array(
                [[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]]
            )
        frames[joint.child] = (p + r @ np.array(joint.xyz), r @ rotation)
    return frames
