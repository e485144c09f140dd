"""Load the arm into a pybullet client, set up for joint-torque control."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pybullet as pb

from bioimp.arm.figures import ARM_JOINTS
from bioimp.arm.models import ArmModel, figures_model
from bioimp.arm.urdf import ModelVariant

DT = 0.001
"""s, the physics step at the paper's 1 kHz control rate (the default)."""
GRAVITY = 9.81
Vector = Sequence[float] | np.ndarray


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """3-vector cross product (numpy's general one costs ~10x more per call)."""
    return np.array(
        (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])
    )


def connect(gui: bool = False, dt: float = DT) -> int:
    """A new pybullet client (DIRECT unless ``gui``) with gravity and a ``dt`` (1 ms) step.

    The step is taken explicitly (``stepSimulation``); real-time simulation stays off, and the
    solver is configured the same way every time so runs are reproducible.
    """
    if gui and not os.environ.get("DISPLAY"):
        # pybullet would print "cannot connect to X server" and exit the whole process.
        raise RuntimeError("the pybullet window needs a display: DISPLAY is not set")
    client = pb.connect(pb.GUI if gui else pb.DIRECT)
    if client < 0:
        raise RuntimeError("pybullet could not connect (GUI needs a display)")
    pb.setGravity(0.0, 0.0, -GRAVITY, physicsClientId=client)
    pb.setTimeStep(dt, physicsClientId=client)
    pb.setRealTimeSimulation(0, physicsClientId=client)
    pb.setPhysicsEngineParameter(
        numSubSteps=0, deterministicOverlappingPairs=1, physicsClientId=client
    )
    if gui:
        pb.configureDebugVisualizer(pb.COV_ENABLE_GUI, 0, physicsClientId=client)
        pb.resetDebugVisualizerCamera(1.8, 130.0, -25.0, (0.4, 0.5, 0.2), physicsClientId=client)
    return client


@dataclass
class ArmHandle:
    """The loaded arm. Joint vectors are numpy arrays in the model's command order."""

    client: int
    body: int
    joints: tuple[int, ...]
    """pybullet joint indices in command order (Baxter left: S0..W2)."""
    links: dict[str, int]
    """pybullet link index by link name (the root link is -1)."""
    damping: np.ndarray = field(default_factory=lambda: np.array([j.damping for j in ARM_JOINTS]))
    """Nm s/rad, viscous joint damping applied by ``passive_torques`` (the source's 0.7)."""
    order: np.ndarray | None = None
    """Command index of each of pybullet's degrees of freedom (they come in joint-index order),
    None when the command order is pybullet's (no reordering on the 1 kHz path)."""

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint angles (rad) and velocities (rad/s)."""
        states = pb.getJointStates(self.body, self.joints, physicsClientId=self.client)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def reset(self, q: Vector, qd: Vector | None = None) -> None:
        """Teleport the joints (no dynamics), e.g. to start at the neutral pose."""
        velocities = [0.0] * len(self.joints) if qd is None else qd
        for index, angle, rate in zip(self.joints, q, velocities, strict=True):
            pb.resetJointState(
                self.body, index, float(angle), float(rate), physicsClientId=self.client
            )

    def gravity_torques(self, q: Vector) -> np.ndarray:
        """Nm, the joint torques that hold the arm (and tool) static at ``q`` against gravity."""
        zeros = [0.0] * len(self.joints)
        if self.order is not None:
            q = np.asarray(q)[self.order]
        tau = pb.calculateInverseDynamics(
            self.body, [float(a) for a in q], zeros, zeros, physicsClientId=self.client
        )
        if self.order is None:
            return np.array(tau)
        out = np.empty(len(self.joints))
        out[self.order] = tau
        return out

    def mass_matrix(self, q: Vector) -> np.ndarray:
        """kg m^2, the n x n joint-space inertia matrix at ``q``."""
        if self.order is not None:
            q = np.asarray(q)[self.order]
        m = np.array(
            pb.calculateMassMatrix(self.body, [float(a) for a in q], physicsClientId=self.client)
        )
        if self.order is None:
            return m
        out = np.empty_like(m)
        out[np.ix_(self.order, self.order)] = m
        return out

    def passive_torques(self, qd: np.ndarray) -> np.ndarray:
        """Nm, joint damping at velocity ``qd`` (the joints' own losses, not a motor's)."""
        return -self.damping * qd

    def apply_torques(self, tau: Vector) -> None:
        """Joint torques for the next ``stepSimulation`` only: re-apply them every step."""
        pb.setJointMotorControlArray(
            self.body,
            self.joints,
            pb.TORQUE_CONTROL,
            forces=[float(t) for t in tau],
            physicsClientId=self.client,
        )

    def link_pose(self, link: str) -> tuple[np.ndarray, np.ndarray]:
        """World position and 3x3 rotation of a link's URDF frame."""
        index = self.links[link]
        if index < 0:
            pos, orn = pb.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        else:
            s = pb.getLinkState(
                self.body, index, computeForwardKinematics=1, physicsClientId=self.client
            )
            pos, orn = s[4], s[5]
        rotation = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        return np.array(pos), rotation

    def link_state(self, link: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """World pose and velocity of a link's URDF frame in one query: position (m), 3x3
        rotation, linear velocity of the frame origin (m/s), angular velocity (rad/s)."""
        s = pb.getLinkState(
            self.body,
            self.links[link],
            computeLinkVelocity=1,
            computeForwardKinematics=1,
            physicsClientId=self.client,
        )
        # Bullet reports the COM's linear velocity; move it to the URDF frame origin.
        com, frame = np.array(s[0]), np.array(s[4])
        v_com, omega = np.array(s[6]), np.array(s[7])
        rotation = np.array(pb.getMatrixFromQuaternion(s[5])).reshape(3, 3)
        return frame, rotation, v_com + cross(omega, frame - com), omega

    def apply_force(self, link: str, force: Vector, point: Vector) -> None:
        """A world-frame force (N) at a world point for the next step only."""
        pb.applyExternalForce(
            self.body,
            self.links[link],
            [float(f) for f in force],
            [float(p) for p in point],
            pb.WORLD_FRAME,
            physicsClientId=self.client,
        )

    def apply_torque(self, link: str, torque: Vector) -> None:
        """A world-frame torque (Nm) on a link for the next step only."""
        pb.applyExternalTorque(
            self.body,
            self.links[link],
            [float(t) for t in torque],
            pb.WORLD_FRAME,
            physicsClientId=self.client,
        )

    def link_mass(self, link: str) -> float:
        return float(
            pb.getDynamicsInfo(self.body, self.links[link], physicsClientId=self.client)[0]
        )


def load(
    client: int, tool: str = "gripper", q: Vector | None = None, variant: ModelVariant | None = None
) -> ArmHandle:
    """The project's Baxter left arm (the figures) with ``tool``: ``load_model`` of
    ``figures_model(tool, variant)``."""
    return load_model(client, figures_model(tool, variant), q)


def load_model(client: int, model: ArmModel, q: Vector | None = None) -> ArmHandle:
    """Load ``model`` into ``client``, fixed base at the world origin.

    Torque-control setup: the default velocity motors are disabled (force 0), Bullet's own
    link and joint damping are zeroed (``passive_torques`` supplies the joint damping instead,
    explicitly), and the inertias come from the URDF, not from the collision shapes.
    """
    fd, path = tempfile.mkstemp(prefix="arm_", suffix=".urdf")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(model.urdf)
        body = pb.loadURDF(
            path, useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=client
        )
    finally:
        os.unlink(path)
    links = {pb.getBodyInfo(body, physicsClientId=client)[0].decode(): -1}
    by_name = {}
    for index in range(pb.getNumJoints(body, physicsClientId=client)):
        info = pb.getJointInfo(body, index, physicsClientId=client)
        by_name[info[1].decode()] = index
        links[info[12].decode()] = index
        pb.changeDynamics(
            body,
            index,
            linearDamping=0.0,
            angularDamping=0.0,
            jointDamping=0.0,
            physicsClientId=client,
        )
    joints = tuple(by_name[name] for name in model.joints)
    pb.setJointMotorControlArray(
        body, joints, pb.VELOCITY_CONTROL, forces=[0.0] * len(joints), physicsClientId=client
    )
    order = np.argsort(joints)
    arm = ArmHandle(
        client,
        body,
        joints,
        links,
        np.array(model.damping),
        None if (order == np.arange(len(joints))).all() else order,
    )
    if q is not None:
        arm.reset(q)
    return arm
