"""The arm an experiment runs on (``bioimp experiment --model``): what applies to it, its gains,
and whether the paper's claims are about it.

The paper's claims are about Baxter: its left arm (the project's figures, the default) and the
mirrored right arm (the left's mirror image, shaken with the mirrored force). On any other arm
the experiment runs the same scenario and analysis and reports the same figures and verdicts,
labelled as not the paper's arm. Gains: the paper's presets for Baxter; ``panda``'s and
``ur5``'s stored presets; for any other arm the documented rule (docs/controller.md "Presets for other arms"),
computed here from the model, which is how the stored panda and ur5 presets were made.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Final, cast

import numpy as np

from bioimp.arm.models import ArmModel, model
from schemas.keys import ROBOT_ID_PATTERN
from schemas.messages import Gains
from schemas.presets import (
    RULE_CAP_NM,
    RULE_ERROR_AT_CAP_RAD,
    RULE_ETA_ZETA,
    RULE_K_RANGE,
    ExperimentName,
    PresetName,
    preset,
)

PAPER_ARMS: Final = ("baxter-left", "baxter-right")
"""The arms the paper's claims are about."""
BAXTER_PRESETS: Final[tuple[PresetName, ...]] = ("disturbance", "sawing")
STORED_PRESETS: Final[dict[str, tuple[PresetName, ...]]] = {
    "baxter-left": BAXTER_PRESETS,
    "baxter-right": BAXTER_PRESETS,
    "panda": ("panda",),
    "ur5": ("ur5",),
}
"""The presets that apply to each named arm; an arm not listed gets the rule's gains."""
SAWING_ARM: Final = "baxter-left"
"""The only arm that carries the sawing scenario's tool frame: the saw (``saw``,
bioimp.arm.tools) mounted on the project's Baxter-left figures, laid in its guide at Baxter's
sawing posture."""


class ArmRefused(ValueError):
    """The experiment cannot run on this arm (the message says why)."""


@dataclass(frozen=True)
class ExperimentArm:
    name: str
    """As given to ``--model``: a model name or a PATH.urdf."""
    arm: ArmModel
    robot: str
    """The robot id on the experiment's private bus."""
    presets: tuple[PresetName, ...]
    """The stored presets that apply (empty: the rule's gains)."""

    @property
    def paper(self) -> bool:
        return self.name in PAPER_ARMS

    @property
    def title(self) -> str:
        """How the report names the arm."""
        if self.name == "baxter-left":
            return "the simulated Baxter left arm"
        if self.name == "baxter-right":
            return (
                "the simulated Baxter right arm (the left's mirror image, shaken with the "
                "mirrored force)"
            )
        return f"the simulated {self.arm.name} arm ({self.arm.n} joints)"

    def preset_for(self, experiment: ExperimentName, asked: str | None = None) -> PresetName | None:
        """The stored preset the run uses: ``asked`` (refused unless it applies), else the
        experiment's own where it applies, else the arm's; None: the rule's gains."""
        if asked is not None:
            if asked not in self.presets:
                offered = ", ".join(self.presets) or "none (its gains follow the rule)"
                raise ArmRefused(f"--preset {asked} is not for {self.name}; its presets: {offered}")
            return cast(PresetName, asked)
        if experiment in self.presets:
            return experiment
        return self.presets[0] if self.presets else None

    def gains(self, preset_name: PresetName | None) -> Gains:
        """``preset_name``'s gains (``preset_for``), or the rule's for None."""
        return preset(preset_name) if preset_name is not None else rule_gains(self.arm)


def experiment_arm(name: str, experiment: ExperimentName) -> ExperimentArm:
    """The arm ``name`` for ``experiment``, or ArmRefused saying why it cannot run it."""
    if name == "baxter":
        raise ArmRefused(
            "--model baxter is both arms; an experiment runs one: baxter-left or baxter-right"
        )
    try:
        arm = model(name)
    except (OSError, ValueError) as exc:
        raise ArmRefused(f"--model {name}: {exc}") from exc
    if experiment == "sawing" and name != SAWING_ARM:
        raise ArmRefused(
            f"sawing runs on {SAWING_ARM} only: the scenario needs the saw's tool frame (link "
            f"'saw') in its guide at Baxter's sawing posture, and {name} defines "
            + (f"tool frame '{arm.tool_frame}'" if arm.tool_frame else "no tool frame")
        )
    robot = arm.name if re.match(ROBOT_ID_PATTERN, arm.name) else "arm"
    return ExperimentArm(name, arm, robot, STORED_PRESETS.get(name, ()))


def rule_gains(arm: ArmModel) -> Gains:
    """docs/controller.md "Presets for other arms": eta = 2 zeta sqrt(M_ii) at the default
    posture (2 significant digits), cap = min(effort_max, 50 Nm), K_max = cap / 0.25 rad, K_min = K_max / 40, beta =
    K_max / 200, the rest the disturbance preset's, q0 latched at activation."""
    from bioimp.arm.dynamics import Dynamics  # Pinocchio: only when an arm needs the rule

    n = arm.n
    inertia = np.diag(Dynamics(arm).mass_matrix(np.array(arm.default_posture)))
    cap = np.minimum(arm.effort_max, RULE_CAP_NM)
    k_max = cap / RULE_ERROR_AT_CAP_RAD
    paper = preset("disturbance")
    return Gains(
        pi=paper.pi,
        delta=paper.delta,
        alpha=[paper.alpha[0]] * n,
        beta=list(k_max / 200.0),
        a=paper.a,
        b=paper.b,
        eta=[float(f"{e:.2g}") for e in 2 * RULE_ETA_ZETA * np.sqrt(inertia)],
        k_min=list(k_max / RULE_K_RANGE),
        k_max=list(k_max),
        q_desired=None,
        qd_desired=[0.0] * n,
    )
