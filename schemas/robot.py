"""Baxter arm facts that are part of the contract: joint order, names, hard limits.

Figures are Rethink's URDF values for Baxter (baxter_description, SDK 1.2.0); left and right
arms share them. The inertial model used by the simulator lives in ``bioimp.arm``.
"""

from __future__ import annotations

from typing import Final, Literal

N_JOINTS: Final = 7
"""Baxter's joints per arm. Messages carry any robot's n (its description's); 7 is the
contract's arm when no description is served."""
MAX_JOINTS: Final = 32
"""Joints of one robot id, the bound on every per-joint vector (both Baxter arms are 14)."""
EFFORT_RATE_HARD_CAP: Final = 1000.0
"""Nm/s, the largest effort_rate_max any arm may be given (libfranka's kMaxTorqueRate)."""
JOINT_SUFFIXES: Final = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")
Side = Literal["left", "right"]

POSITION_LOWER: Final = (
    -1.70167993878,
    -2.147,
    -3.05417993878,
    -0.05,
    -3.059,
    -1.57079632679,
    -3.059,
)
POSITION_UPPER: Final = (1.70167993878, 1.047, 3.05417993878, 2.618, 3.059, 2.094, 3.059)
VELOCITY_LIMIT: Final = (1.5, 1.5, 1.5, 1.5, 4.0, 4.0, 4.0)
"""rad/s, the URDF's per-joint velocity limits."""
EFFORT_LIMIT: Final = (50.0, 50.0, 50.0, 50.0, 15.0, 15.0, 15.0)
"""Nm, the hard torque caps: no layer may ever command more."""
EFFORT_RATE_LIMIT: Final = (EFFORT_RATE_HARD_CAP,) * 7
"""Nm/s, the hard cap on how fast a commanded joint torque may change: libfranka's
kMaxTorqueRate (1000 Nm/s per joint); Rethink publishes none for Baxter. The law's own torques
change at under 250 Nm/s in the disturbance experiment."""
NEUTRAL_POSE: Final = (0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0)
"""rad, baxter_interface's ``move_to_neutral`` angles."""
SAWING_POSE: Final = (0.0, -0.4, 0.0, 2.0, 0.0, 0.0, 0.0)
"""rad, the sawing posture: elbow well bent, forearm forward, the saw's blade 8 degrees below
horizontal along the reach. From the neutral pose (elbow at 0.75 rad) a stroke along the blade
needs the shoulder to move about half as much as the elbow, and the shoulder stiffens first
(its beta is 10x the elbow's), so the saw travels ~2 cm and E1 and W1 never pass the ~0.35 rad
at which their K grows. Bent like this a stroke is mostly elbow and wrist, as in a person's
sawing, and 85 N pulls give ~11 cm strokes with S1, E1 and W1 all adapting (docs/robot_sim.md)."""
JOINT_INERTIA_MIN: Final = (0.060, 0.59, 0.018, 0.094, 0.0058, 0.0186, 0.00076)
"""kg m^2, the smallest inertia each joint's torque can meet: min over postures of
1 / (M^-1)_ii (the joint moving with the others free) of the bioimp.arm model with its
gripper, sampled over 20 000 random postures within the joint limits and rounded ~5 % down
(S0 meets 0.063 with the arm folded, 3.5 at the neutral pose; W2 0.0008 always). Checked
against the model in tests/bioimp/test_arm.py. The stability guard (schemas.stability) holds
eta sqrt(K_max) T below 2 I."""
STIFFNESS_HARD_CAP: Final = 500.0
"""Nm/rad: the largest K_max accepted. At 1 kHz with D = eta*sqrt(K) this stays well inside
the sampled-data stability margin of the lightest (wrist) links; the paper uses 100-200."""


def joint_names(side: Side = "left") -> tuple[str, ...]:
    return tuple(f"{side}_{suffix}" for suffix in JOINT_SUFFIXES)
