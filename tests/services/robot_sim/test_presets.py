"""The paper's presets hold the simulated arm: the law in-process against ArmSim, lockstep."""

from __future__ import annotations

import numpy as np

from bioimp.arm import DT
from schemas.presets import preset
from services.controller.law import BiomimeticLaw
from services.robot_sim.core import ArmSim
from services.robot_sim.scenarios import Disturbance, Sawing, Scenario


class ShortShake(Disturbance):
    """The disturbance scenario's shake, 0.5-4.5 s instead of 2-16 s, to keep the test short."""

    start_s, stop_s = 0.5, 4.5


def run(
    scenario: Scenario, preset_name: str, seconds: float
) -> tuple[np.ndarray, np.ndarray, ArmSim]:
    sim = ArmSim(scenario)
    law = BiomimeticLaw(preset(preset_name))
    steps = round(seconds / DT)
    errors, stiffness = np.empty((steps, 7)), np.empty((steps, 7))
    q0 = np.array(scenario.start_pose)
    for i in range(steps):
        out = law.step(sim.q.tolist(), sim.qd.tolist())
        sim.step(out.torque)
        errors[i], stiffness[i] = sim.q - q0, out.stiffness
    return errors, stiffness, sim


def window(values: np.ndarray, start_s: float, stop_s: float) -> np.ndarray:
    return values[round(start_s / DT) : round(stop_s / DT)]


def test_disturbance_preset_stiffens_while_shaken_and_relaxes_after() -> None:
    errors, stiffness, sim = run(ShortShake(seed=1), "disturbance", 8.5)
    try:
        assert np.all(np.isfinite(errors)) and sim.mode == "torque"
        assert np.abs(window(errors, 0.0, 0.5)).max() < 1e-3
        shaken = np.abs(window(errors, 0.5, 4.5)).max(axis=0)
        assert shaken.max() < 0.35, "held within 0.35 rad against a 40 N shake"
        peak = window(stiffness, 0.5, 4.5).max(axis=0)
        assert np.all(peak[[0, 1, 3]] > 50.0), "S0, S1, E1 stiffen (10x K_min), like the paper's"
        np.testing.assert_allclose(stiffness[-1], 5.0, err_msg="back to K_min once released")
        assert np.abs(window(errors, 8.0, 8.5)).max() < 0.05
        assert sim.limit_ticks["position"] == 0
    finally:
        sim.close()


def test_sawing_preset_stiffens_s1_e1_w1_in_each_pull_and_relaxes_in_between() -> None:
    errors, stiffness, sim = run(Sawing(seed=1), "sawing", 5.0)
    try:
        assert np.all(np.isfinite(errors)) and sim.mode == "torque"
        assert sim.limit_ticks == {"position": 0, "velocity": 0}
        involved = [1, 3, 5]  # S1, E1, W1
        for cycle in range(2):
            pull_end = 1.0 + 2.0 * cycle + 1.0
            peak = window(stiffness, pull_end - 0.5, pull_end + 0.2)[:, involved].max(axis=0)
            assert np.all(peak > 10.0), f"cycle {cycle}: S1 E1 W1 peak K {peak}"
            late = window(stiffness, pull_end + 0.6, pull_end + 1.0)[:, involved].max(axis=0)
            assert np.all(late == 5.0), f"cycle {cycle}: S1 E1 W1 K {late} late in the relax"
        motion = np.ptp(errors, axis=0)
        assert motion[[0, 2, 4, 6]].max() < 0.1 * motion[[1, 3, 5]].max()
    finally:
        sim.close()
