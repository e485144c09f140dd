"""Gain presets with the paper's values (section 3.2).

The paper gives no damping ratio eta. We use D = eta sqrt(K) with eta chosen per joint from the
simulated arm's reflected inertia at the neutral pose: critical damping of a joint with
inertia I and stiffness K is 2 sqrt(I K), so eta = 2 zeta sqrt(I). The mass-matrix diagonal of
the bioimp.arm model (lumped gripper) at the neutral pose is 3.50 2.87 0.657 0.627 0.0613 0.054
0.0009 kg m^2 (S0..W2); with zeta ~ 0.5 that gives 1.87 1.69 0.81 0.79 0.25 0.23 0.03, rounded
below. W2 keeps 0.05: its link inertia is tiny, and at a 1 kHz sample rate the damping must
stay well under 2 I / dt = 1.8 Nm s/rad (the joint's own 0.7 Nm s/rad counts too); with the
former 0.1, K = 200 gives D = 1.4 and W2 rings in a sustained ~0.03 rad oscillation in the
simulator, with 0.05 it settles. docs/robot_sim.md ("Inertia and eta") shows the measurement.
"""

from __future__ import annotations

from typing import Final, Literal, get_args

from schemas.messages import Gains
from schemas.robot import SAWING_POSE

PresetName = Literal["disturbance", "sawing", "panda", "ur5"]
PRESET_NAMES: Final[tuple[PresetName, ...]] = get_args(PresetName)
ExperimentName = Literal["disturbance", "sawing"]
"""The paper's two tasks, each named after the Baxter preset it runs."""
EXPERIMENT_NAMES: Final[tuple[ExperimentName, ...]] = get_args(ExperimentName)

DEFAULT_ETA: Final = (1.9, 1.7, 0.8, 0.8, 0.25, 0.23, 0.05)

DISTURBANCE: Final = Gains(
    pi=1.3,
    delta=0.01,
    alpha=[8.0] * 7,
    beta=[1.0, 1.0, 0.4, 3.5, 0.3, 0.3, 0.5],
    a=0.1,
    b=10.0,
    eta=list(DEFAULT_ETA),
    k_min=[5.0] * 7,
    k_max=[200.0] * 7,
)

SAWING: Final = Gains(
    pi=1.3,
    delta=0.008,
    alpha=[5.0] * 7,
    beta=[5.0, 2.0, 0.6, 0.2, 0.2, 0.24, 0.75],
    a=0.6,
    b=12.0,
    eta=list(DEFAULT_ETA),
    k_min=[5.0] * 7,
    k_max=[100.0] * 7,
    q_desired=list(SAWING_POSE),
)

RULE_ETA_ZETA: Final = 0.5
RULE_CAP_NM: Final = 50.0
"""The largest torque cap the rule uses: Baxter's shoulder's (the paper's K range is for it)."""
RULE_ERROR_AT_CAP_RAD: Final = 0.25
"""K_max reaches the torque cap at this error: Baxter's 50 Nm / 200 Nm/rad."""
RULE_K_RANGE: Final = 40.0
"""K_max / K_min: Baxter's 200 / 5."""
PANDA: Final = Gains(
    # The rule (docs/controller.md "Presets for other arms"), from bioimp.arm.models' panda:
    # eta = 2 zeta sqrt(M_ii) at its default posture, 2 significant digits; cap = min(the arm's
    # effort_max, 50 Nm); K_max = cap / 0.25 rad; K_min = K_max / 40; beta = 1 x K_max / 200;
    # pi, delta, alpha, a, b the disturbance preset's; q_desired null (hold the posture found
    # at activation). tests/services/robot_sim/test_any_arm.py recomputes it.
    pi=1.3,
    delta=0.01,
    alpha=[8.0] * 7,
    beta=[1.0, 1.0, 1.0, 1.0, 0.24, 0.24, 0.24],
    a=0.1,
    b=10.0,
    eta=[0.73, 1.2, 0.99, 0.98, 0.21, 0.23, 0.082],
    k_min=[5.0, 5.0, 5.0, 5.0, 1.2, 1.2, 1.2],
    k_max=[200.0, 200.0, 200.0, 200.0, 48.0, 48.0, 48.0],
    q_desired=None,
)
UR5: Final = Gains(
    # The same rule from bioimp.arm.models' ur5 (6 joints; its caps 150 / 28 Nm).
    pi=1.3,
    delta=0.01,
    alpha=[8.0] * 6,
    beta=[1.0, 1.0, 1.0, 0.56, 0.56, 0.56],
    a=0.1,
    b=10.0,
    eta=[1.3, 1.6, 0.92, 0.49, 0.5, 0.13],
    k_min=[5.0, 5.0, 5.0, 2.8, 2.8, 2.8],
    k_max=[200.0, 200.0, 200.0, 112.0, 112.0, 112.0],
    q_desired=None,
)
PRESETS: Final[dict[str, Gains]] = {
    "disturbance": DISTURBANCE,
    "sawing": SAWING,
    "panda": PANDA,
    "ur5": UR5,
}


def preset(name: str) -> Gains:
    """A fresh copy of a preset (callers may mutate it), every vector n long."""
    try:
        gains = PRESETS[name]
        return gains.for_joints(gains.n).model_copy(deep=True)
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}") from None
