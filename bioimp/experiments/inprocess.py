"""One experiment run in a single process: ``ArmSim`` and the law in lockstep, no transport.

For quick checks of the claims on the real simulator (tests, development). What the real
stack adds around the same law (the controller's torque-rate limit and saturation, the bus)
is absent, so its numbers may differ slightly from ``bioimp experiment``'s; the experiment's
report always comes from the stack.
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np

from bioimp.experiments.arms import experiment_arm
from bioimp.experiments.claims_v2 import CONTROLS, control_gains, evaluate_v2
from bioimp.experiments.experiment import DEFAULT_DURATION_S, fixed
from bioimp.experiments.recording import Recording, joint_labels
from schemas.messages import Gains
from schemas.presets import PRESET_NAMES, ExperimentName
from services.controller.law import BiomimeticLaw
from services.robot_sim.core import ArmSim
from services.robot_sim.nonideal import parse_effects

SCENARIO_EVERY = 10
"""ScenarioState every 10th step, as the sim publishes it."""


def run(
    experiment: ExperimentName,
    gains: Gains,
    seconds: float,
    seed: int = 1,
    effects: str = "all",
    model: str = "baxter-left",
) -> Recording:
    """``model``: the arm (bioimp.experiments.arms; other than baxter-left, effects none)."""
    sim = ArmSim(experiment, seed=seed, effects=parse_effects(effects), model=model)
    try:
        law = BiomimeticLaw(gains)
        if gains.q_desired is None:  # hold where the arm starts, as the controller does
            law.latch(sim.measured[0].tolist())
        n = round(seconds / sim.period_s) + 1
        cols = {k: np.empty((n, sim.n)) for k in ("q", "e", "q0", "k", "tau", "u", "eps")}
        t = np.empty(n)
        scen_t, phase, force, saw, cycle = [], [], [], [], []
        for i in range(n):
            q, qd, effort = sim.measured
            out = law.step(q.tolist(), qd.tolist())
            t[i] = sim.sim_time
            cols["q"][i], cols["e"][i] = q, effort
            cols["q0"][i], cols["k"][i] = out.q_desired, out.stiffness
            cols["tau"][i], cols["u"][i] = out.torque, out.feedforward
            cols["eps"][i] = out.sliding_error
            if i % SCENARIO_EVERY == 0:
                p = sim.partner
                scen_t.append(sim.sim_time)
                phase.append(p.phase)
                force.append(p.force)
                saw.append(np.nan if p.saw_position is None else p.saw_position)
                cycle.append(-1 if p.cycle is None else p.cycle)
            if i < n - 1:
                sim.step(out.torque)
        return Recording(
            t=t,
            received=t - t[0],
            position=cols["q"],
            effort=cols["e"],
            q_desired=cols["q0"],
            stiffness=cols["k"],
            torque=cols["tau"],
            feedforward=cols["u"],
            sliding_error=cols["eps"],
            scenario_t=np.asarray(scen_t),
            phase=phase,
            force=np.asarray(force, dtype=float).reshape(-1, 3),
            saw_position=np.asarray(saw, dtype=float),
            cycle=np.asarray(cycle, dtype=int),
            joints=joint_labels(list(sim.model.joints)),
        )
    finally:
        sim.close()


def run_seed(
    experiment: ExperimentName,
    seed: int,
    seconds: float,
    effects: str = "all",
    controls: bool = True,
    model: str = "baxter-left",
) -> dict[str, Any]:
    """Claims v2 of one seed (with the fixed-K runs and, with ``controls``, the controls),
    shaped like ``summary.json``'s claims/controls parts for ``stats.aggregate``; ``model``'s
    gains as ``bioimp experiment --model`` chooses them."""
    arm = experiment_arm(model, experiment)
    gains = arm.gains(arm.preset_for(experiment))

    def one(g: Gains) -> Recording:
        return run(experiment, g, seconds, seed, effects, model)

    recs = {
        "adaptive": one(gains),
        "fixed_k_min": one(fixed(gains, gains.k_min)),
        "fixed_k_max": one(fixed(gains, gains.k_max)),
    }
    ref = {k: recs[k] for k in ("fixed_k_min", "fixed_k_max")}
    claims = evaluate_v2(experiment, recs["adaptive"], gains, ref)
    judged: dict[str, dict[str, Any]] = {}
    for control in CONTROLS if controls else ():
        rec = recs["fixed_k_min"] if control == "kfixed" else one(control_gains(gains, control))
        judged[control] = {
            c.id: {"verdict": "pass" if c.passed else "FAIL", "margin": c.values.get("margin")}
            for c in evaluate_v2(experiment, rec, gains, ref)
        }
    return {
        "config": {
            "effects": effects,
            "duration_s": seconds,
            "seed": seed,
            "in_process": True,
            "model": model,
        },
        "claims": [c.as_dict() for c in claims],
        "controls": judged,
    }


def main(argv: list[str] | None = None) -> int:
    """python -m bioimp.experiments.inprocess disturbance|sawing SEEDS OUT_DIR [EFFECTS]"""
    import sys
    from pathlib import Path

    from bioimp.experiments.stats import write_stats

    args = sys.argv[1:] if argv is None else argv
    if args[0] not in PRESET_NAMES:
        print(f"unknown experiment {args[0]!r}; choose one of {PRESET_NAMES}", file=sys.stderr)
        return 2
    experiment, seeds, out = cast(ExperimentName, args[0]), int(args[1]), Path(args[2])
    effects = args[3] if len(args) > 3 else "all"
    seconds = DEFAULT_DURATION_S[experiment]
    summaries = {s: run_seed(experiment, s, seconds, effects) for s in range(1, seeds + 1)}
    stats = write_stats(out, experiment, summaries)
    for row in stats["claims"]:
        print(f"  {row['id']}: {row['holds_text']}, margins {row['margin']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
