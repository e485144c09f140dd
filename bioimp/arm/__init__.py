"""Arm models, shared by the simulator and the gateway's emulator: the project's Baxter left
arm, written from Rethink's baxter_description figures (``bioimp.arm.figures``; primitives
only), and any arm by name or URDF (``bioimp.arm.models``; Pinocchio dynamics in
``bioimp.arm.dynamics``, imported on demand).

API (stable):

``urdf_text(tool="gripper") -> str``
    URDF of base → torso → left_arm_mount → S0 S1 E0 E1 W0 W1 W2 → left_hand, plus a tool
    fixed to the hand: ``"gripper"`` (the electric gripper lumped into one plausible rigid
    body, 0.36 kg), ``"saw"`` (the sawing experiment's saw, 0.784 kg) or ``"none"``. Numbers
    and derivations: ``bioimp.arm.tools``.
``connect(gui=False, dt=DT) -> int``
    A pybullet client id (DIRECT, or GUI) with gravity -9.81 z and a ``dt`` (1 ms) time step.
``load(client, tool="gripper", q=None) -> ArmHandle``
    Load the arm into a pybullet client, fixed base at the origin, ready for torque control:
    default velocity motors disabled (force 0), Bullet's damping zeroed, inertias from the
    figures (``URDF_USE_INERTIA_FROM_FILE``). Optionally teleport to ``q``.
``load_model(client, model, q=None) -> ArmHandle``
    The same for any ``bioimp.arm.models.ArmModel`` (n joints, command order by name).
``ArmHandle``
    ``joints`` (pybullet joint indices in command order: S0..W2 for Baxter), ``links`` (name → link index),
    ``state() -> (q, qd)``, ``reset(q, qd=None)``, ``gravity_torques(q)`` (Nm, via
    ``calculateInverseDynamics(q, 0, 0)``: the torque that holds the arm at ``q``),
    ``mass_matrix(q)`` (n x n), ``passive_torques(qd)`` (the joints' viscous damping, to be
    added by the caller), ``apply_torques(tau)`` (TORQUE_CONTROL for the next step only: call
    every step before ``stepSimulation``), ``link_pose(name)``, ``link_state(name)`` (pose and velocity),
    ``apply_force(name, force, point)``, ``apply_torque(name, torque)``, ``link_mass(name)``.
``link_frames(q)``
    Independent numpy forward kinematics of the figures: link name → (position, rotation).

Constants: ``DT`` (1 ms), ``ARM_JOINTS`` (figures of S0..W2), ``MOVING_MASS`` (19.71 kg,
upper shoulder to hand, without tool), ``TOOLS``.
"""

from bioimp.arm.bullet import DT, ArmHandle, connect, load, load_model
from bioimp.arm.figures import ARM_JOINTS, JOINTS, LINKS, MOVING_LINKS, MOVING_MASS
from bioimp.arm.kinematics import link_frames
from bioimp.arm.tools import GRIPPER, SAW, TOOLS
from bioimp.arm.urdf import ModelVariant, urdf_text

__all__ = [
    "ARM_JOINTS",
    "DT",
    "GRIPPER",
    "JOINTS",
    "LINKS",
    "MOVING_LINKS",
    "MOVING_MASS",
    "ModelVariant",
    "SAW",
    "TOOLS",
    "ArmHandle",
    "connect",
    "link_frames",
    "load",
    "load_model",
    "urdf_text",
]
