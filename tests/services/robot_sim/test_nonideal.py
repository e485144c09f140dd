"""The non-ideal arm and the partner with a body, in-process (services/robot_sim/nonideal.py,
partners.py): the ideal arm is today's bit for bit, each effect is seeded, switchable and
does what docs/robot_sim.md says."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from schemas.presets import preset
from services.controller.law import BiomimeticLaw
from services.robot_sim.core import ArmSim
from services.robot_sim.nonideal import EFFECTS, NonIdeal, parse_effects
from services.robot_sim.partners import SLOT_CLEARANCE_M, HandDisturbance, ReactingSawing

BASELINE = Path(__file__).with_name("ideal_baseline.json")
"""q, q_dot, effort and K every 250 steps of the law against ArmSim (disturbance 3 s, sawing
2.5 s, seed 1), recorded from the simulator before the non-ideal arm existed."""


def run_law(sim: ArmSim, name: str, steps: int) -> list[np.ndarray]:
    law = BiomimeticLaw(preset(name))
    rows = []
    for _ in range(steps):
        q, qd, _effort = sim.measured
        sim.step(law.step(q.tolist(), qd.tolist()).torque)
        rows.append(sim.q.copy())
    return rows


@pytest.mark.parametrize(("name", "seconds"), [("disturbance", 3.0), ("sawing", 2.5)])
def test_the_ideal_arm_reproduces_the_recorded_trajectories(name: str, seconds: float) -> None:
    baseline = json.loads(BASELINE.read_text())[name]
    sim = ArmSim(name, seed=1)
    try:
        law = BiomimeticLaw(preset(name))
        rows = iter(baseline)
        for i in range(round(seconds / 0.001)):
            q, qd, _ = sim.measured
            out = law.step(q.tolist(), qd.tolist())
            sim.step(out.torque)
            if (i + 1) % 250 == 0:
                row = next(rows)
                np.testing.assert_allclose(sim.q, row["q"], rtol=0, atol=1e-12)
                np.testing.assert_allclose(sim.qd, row["qd"], rtol=0, atol=1e-12)
                np.testing.assert_allclose(sim.effort, row["effort"], rtol=0, atol=1e-12)
                np.testing.assert_allclose(out.stiffness, row["k"], rtol=0, atol=1e-12)
    finally:
        sim.close()


def test_effects_parse() -> None:
    assert parse_effects("all") == frozenset(EFFECTS)
    assert parse_effects("none") == parse_effects("") == frozenset()
    assert parse_effects("friction, lag") == {"friction", "lag"}
    with pytest.raises(ValueError, match="unknown effect"):
        parse_effects("friction,magic")


def test_same_seed_same_run_and_each_effect_changes_it() -> None:
    def trajectory(effects: str, seed: int = 3) -> np.ndarray:
        sim = ArmSim("disturbance", seed=seed, effects=parse_effects(effects))
        try:
            return np.array(run_law(sim, "disturbance", 2600))
        finally:
            sim.close()

    everything = trajectory("all")
    np.testing.assert_array_equal(everything, trajectory("all"))
    assert np.abs(everything - trajectory("all", seed=4)).max() > 1e-4
    ideal = trajectory("none")
    for effect in EFFECTS:
        alone = trajectory(effect)
        assert np.abs(alone - ideal).max() > 1e-7, f"{effect} alone changes nothing"


def test_encoder_quantises_adds_velocity_noise_and_the_state_lags() -> None:
    sim = ArmSim("none", seed=2, effects=parse_effects("encoder,delay"))
    try:
        real = sim.nonideal
        assert real is not None and real.state_delay_steps in (1, 2)
        published, true = [], []
        for _ in range(40):
            sim.step(np.array([2.0, 0, 0, 0, 0, 0, 0]))  # S0 starts to turn
            published.append(sim.measured[0][0])
            true.append(sim.q[0])
        q = np.array(published)
        ticks = q / real.resolution_rad
        np.testing.assert_allclose(ticks, np.round(ticks), atol=1e-6)
        d = real.state_delay_steps
        np.testing.assert_allclose(
            q[d:], np.round(np.array(true[:-d]) / real.resolution_rad) * real.resolution_rad
        )
        noise = sim.measured[1] - sim.qd  # (true qd moved on d steps; noise dominates W2 at rest)
        assert 0.0 < np.abs(noise[4:]).max() < 0.2
    finally:
        sim.close()


def test_the_torque_loop_lags_a_step_like_a_first_order_system() -> None:
    sim = ArmSim("none", seed=5, effects=parse_effects("lag"))
    try:
        real = sim.nonideal
        assert real is not None
        tau_s = float(real.lag_s[6])
        for _ in range(50):  # settle on the held posture (lag on the gravity channel too)
            sim.step(np.zeros(7))
        start = sim.effort[6]
        command = np.zeros(7)
        command[6] = 0.05  # Nm on W2: small, so the wrist stays far from its speed limit
        steps = round(tau_s / 0.001)
        for _ in range(steps):
            sim.step(command)
        covered = (sim.effort[6] - start) / command[6]
        expected = 1.0 - np.exp(-steps * 0.001 / tau_s)  # 1 - 1/e after one time constant
        assert abs(covered - expected) < 0.05, (covered, expected)
    finally:
        sim.close()


def test_friction_opposes_motion_and_the_gravity_model_is_perturbed() -> None:
    real = NonIdeal(frozenset({"friction", "gravity_model"}), 7, 0.001, "gripper")
    torque = real.friction_torques(np.array([1.0, -1.0, 0.5, -0.5, 0.2, -0.2, 0.0]))
    assert np.all(torque[:6] * np.array([1, -1, 1, -1, 1, -1]) < 0) and torque[6] == 0.0
    scales = dict(real.mass_scale)
    assert all(0.96 <= s <= 1.04 for s in scales.values()) and len(set(scales.values())) > 1
    # Gravity compensation from the perturbed model: a zero command no longer holds the arm.
    drift = {}
    for effects in ("none", "gravity_model"):
        sim = ArmSim("none", seed=7, effects=parse_effects(effects))
        try:
            for _ in range(1000):
                sim.step(np.zeros(7))
            drift[effects] = float(np.abs(sim.q - sim.scenario.start_pose).max())
        finally:
            sim.close()
    assert drift["none"] < 1e-3 < drift["gravity_model"], drift


def test_rotor_inertia_adds_to_each_joints_inertia() -> None:
    ideal, heavy = ArmSim("none"), ArmSim("none", seed=1, effects=parse_effects("rotor"))
    try:
        assert heavy.nonideal is not None
        added = np.diag(heavy.arm.mass_matrix(heavy.q)) - np.diag(ideal.arm.mass_matrix(ideal.q))
        # Each joint gains at least its own rotor; upstream joints see the discs' J/2 too.
        assert np.all(added >= heavy.nonideal.rotor_kg_m2 - 1e-9)
        assert np.all(added <= 3.0 * heavy.nonideal.rotor_kg_m2.sum())
    finally:
        ideal.close()
        heavy.close()


def test_the_hand_grips_off_axis_and_pushes_with_a_force_and_a_moment() -> None:
    partner = HandDisturbance(seed=2)
    assert 1.0 <= partner.mass_kg <= 2.0 and 200.0 <= partner.stiffness_n_m <= 600.0
    sim = ArmSim(partner, effects=parse_effects("partner"))
    try:
        law = BiomimeticLaw(preset("disturbance"))
        w2_motion = []
        for _ in range(4000):  # 2 s idle, then 2 s of shaking
            q, qd, _ = sim.measured
            sim.step(law.step(q.tolist(), qd.tolist()).torque)
            w2_motion.append(abs(sim.q[6] - sim.scenario.start_pose[6]))
        assert sim.partner.phase == "shaking" and np.linalg.norm(sim.partner.force) > 1.0
        # The grasp is off W2's axis (and the grip turns it): W2 moves, unlike with a force at
        # the wrist frame's origin.
        assert max(w2_motion[2000:]) > 10 * max(max(w2_motion[:1900]), 1e-6)
    finally:
        sim.close()


def test_the_sawyer_reacts_and_the_blade_plays_in_its_slot() -> None:
    sim = ArmSim("sawing", seed=1, effects=parse_effects("partner"))
    try:
        assert isinstance(sim.scenario, ReactingSawing)
        law = BiomimeticLaw(preset("sawing"))
        phases, offsets = [], []
        partner = sim.scenario
        for _ in range(8000):
            q, qd, _ = sim.measured
            sim.step(law.step(q.tolist(), qd.tolist()).torque)
            phases.append(sim.partner.phase)
            position, rotation = sim.arm.link_pose("saw")
            point = position + rotation @ partner.line_points[0]
            off = point - partner.origin
            offsets.append(
                float(np.linalg.norm(off - (off @ partner.direction) * partner.direction))
            )
        starts = [i for i in range(1, len(phases)) if phases[i] == "pull" != phases[i - 1]]
        assert len(starts) >= 3, "the partner pulls again after each relax"
        periods = np.diff(starts) * 0.001
        assert periods.std() > 0.005, "a reacting partner's cycles are not a clock's"
        # The blade wanders within the slot's play, and the walls hold it near it.
        assert max(offsets) > 0.3 * SLOT_CLEARANCE_M and max(offsets) < SLOT_CLEARANCE_M + 0.002
    finally:
        sim.close()
