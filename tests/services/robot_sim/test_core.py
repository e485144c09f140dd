"""The simulated robot side in-process: physics, Baxter's rules, the partner, determinism."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np
import pytest

from bioimp.arm import DT
from schemas.messages import SafetyLimits
from schemas.robot import EFFORT_LIMIT, JOINT_INERTIA_MIN, NEUTRAL_POSE
from services.robot_sim.core import ArmSim
from services.robot_sim.scenarios import Disturbance, Sawing

Q0 = np.array(NEUTRAL_POSE)
STIFFNESS = np.array([150.0, 150.0, 60.0, 60.0, 15.0, 15.0, 5.0])
DAMPING = np.array([15.0, 12.0, 4.0, 4.0, 0.6, 0.6, 0.05])
"""About half of critical for the gripper arm's inertia at the neutral pose (W2: 0.0009 kg m^2,
so a 1 ms loop must keep its damping well under 2 I/dt = 1.8 Nm s/rad)."""


def hold_start(sim: ArmSim) -> np.ndarray:
    """A plain joint PD to the scenario's start pose: a deterministic stand-in for the
    controller."""
    return STIFFNESS * (np.array(sim.scenario.start_pose) - sim.q) - DAMPING * sim.qd


@pytest.fixture
def make_sim() -> Iterator[Callable[..., ArmSim]]:
    sims: list[ArmSim] = []

    def make(*args: object, **kwargs: object) -> ArmSim:
        sim = ArmSim(*args, **kwargs)  # type: ignore[arg-type]
        sims.append(sim)
        return sim

    yield make
    for sim in sims:
        sim.close()


def run(sim: ArmSim, steps: int, controller: Callable[[ArmSim], np.ndarray | None]) -> np.ndarray:
    """Step ``steps`` times; returns the joint angles after each step."""
    out = np.empty((steps, 7))
    for i in range(steps):
        sim.step(controller(sim))
        out[i] = sim.q
    return out


def zero(_sim: ArmSim) -> np.ndarray:
    return np.zeros(7)


def test_gravity_compensation_holds_the_neutral_pose_with_zero_command(make_sim) -> None:
    sim = make_sim()
    q = run(sim, 2000, zero)
    assert np.abs(q - Q0).max() < 1e-3
    assert sim.mode == "torque"


def test_without_gravity_compensation_the_arm_falls(make_sim) -> None:
    sim = make_sim(gravity_compensation=False)
    q = run(sim, 2000, zero)
    assert np.abs(q[-1] - Q0).max() > 0.3, "a zero torque command cannot hold the arm up"


def test_effort_is_the_saturated_command_plus_the_gravity_channel(make_sim) -> None:
    tight = SafetyLimits(effort_max=[10.0] * 4 + [2.0] * 3)
    sim = make_sim(limits=tight)
    command = np.array([1000.0, -1000.0, 3.0, -2.0, 100.0, -100.0, 0.5])
    for _ in range(12):  # 1000 Nm/s: the channel needs 10 ms to reach the 10 Nm cap
        gravity = sim.arm.gravity_torques(sim.q)
        sim.step(command)
    expected = np.clip(command, -np.array(tight.effort_max), tight.effort_max) + gravity
    np.testing.assert_allclose(sim.effort, expected)

    tighter = SafetyLimits(effort_max=[5.0] * 4 + [1.0] * 3)
    sim.set_limits(tighter)  # a lowered cap applies at once, rate limit or not
    gravity = sim.arm.gravity_torques(sim.q)
    sim.step(command)
    np.testing.assert_allclose(
        sim.effort - gravity, np.clip(command, -np.array(tighter.effort_max), tighter.effort_max)
    )
    assert np.all(np.abs(sim.effort - gravity) <= EFFORT_LIMIT)


def test_watchdog_trips_within_the_timeout_holds_and_resumes(make_sim) -> None:
    sim = make_sim(limits=SafetyLimits(command_timeout_s=0.02))
    run(sim, 200, zero)
    assert sim.mode == "torque"
    ticks = 0
    while sim.mode == "torque":
        sim.step(None)
        ticks += 1
        assert ticks <= round(0.02 / DT) + 1, "safe mode within command_timeout_s + 1 tick"
    assert sim.mode == "safe" and sim.watchdog_trips == 1
    held = sim.q.copy()
    # The hold keeps the posture even when pushed: 20 N on the wrist for 0.5 s.
    sim.perturb("left_wrist", (0.0, 20.0, 0.0), (0.0, 0.0, 0.0), 0.5)
    q = run(sim, 1500, lambda _s: None)
    assert np.abs(q - held).max() < 0.05
    assert np.abs(q[-1] - held).max() < 2e-3
    assert sim.mode == "safe"
    sim.step(np.zeros(7))
    assert sim.mode == "torque", "a fresh command leaves safe mode"


def test_estop_latches_until_reset_then_waits_for_fresh_commands(make_sim) -> None:
    sim = make_sim()
    run(sim, 10, zero)
    sim.engage_estop("test", "pytest")
    held = sim.q.copy()
    q = run(sim, 500, lambda _s: np.full(7, 5.0))
    assert sim.mode == "estop", "commands never leave a latched e-stop"
    assert np.abs(q - held).max() < 2e-3, "the commands never reached a joint"
    sim.reset_estop()
    assert sim.mode == "safe"
    sim.step(None)
    assert sim.mode == "safe"
    sim.step(np.zeros(7))
    assert sim.mode == "torque"


def test_malformed_commands_count_as_missing(make_sim) -> None:
    sim = make_sim()
    run(sim, 5, zero)
    before = sim.missed_commands
    for bad in ([np.nan] * 7, [0.0] * 6, [np.inf] + [0.0] * 6):
        sim.step(bad)
    assert sim.missed_commands == before + 3
    assert np.all(np.isfinite(sim.q))


def test_joint_limits_stop_a_joint_driven_past_them(make_sim) -> None:
    limits = SafetyLimits(position_max=[1.7, 1.0, 3.0, 0.9, 3.0, 2.0, 3.0])
    sim = make_sim(limits=limits)
    push = np.array([0.0, 0.0, 0.0, 30.0, 0.0, 0.0, 0.0])
    q = run(sim, 1500, lambda _s: push)
    assert sim.limit_ticks["position"] > 0
    assert sim.limit_ticks["velocity"] > 0, "the push first overspeeds E1"
    assert q[:, 3].max() < 0.9 + 0.15
    assert abs(q[-1, 3] - 0.9) < 0.1


def test_disturbance_force_is_zero_outside_about_2_to_16_s() -> None:
    partner = Disturbance(seed=3)
    times = np.arange(0.0, 30.0, 0.01)
    magnitude = np.array([np.linalg.norm(partner.force_at(t)) for t in times])
    assert np.all(magnitude[times <= 2.0] == 0.0)
    assert np.all(magnitude[times >= 16.0] == 0.0)
    shaking = magnitude[(times > 3.0) & (times < 15.0)]
    assert shaking.min() > 0.0 and shaking.max() <= 40.0 + 1e-9
    assert 8.0 < np.sqrt(np.mean(shaking**2)) < 30.0, "a person's strength"
    directions = np.array([partner.force_at(t) for t in times[(times > 3) & (times < 15)]])
    assert (np.sign(directions[:, :2]) > 0).any(0).all() and (np.sign(directions[:, :2]) < 0).any(
        0
    ).all()


def test_disturbance_pushes_the_arm_and_lockstep_is_deterministic(make_sim) -> None:
    runs = [make_sim("disturbance", seed=seed) for seed in (7, 7, 8)]
    trajectories = [run(sim, 3000, hold_start) for sim in runs]
    assert np.array_equal(trajectories[0], trajectories[1]), "same seed, bit-identical"
    assert not np.array_equal(trajectories[0], trajectories[2]), "different seeds differ"
    before = trajectories[0][:2000]
    assert np.abs(before - Q0).max() < 1e-3, "nothing happens before 2 s"
    assert np.abs(trajectories[0][2500:] - Q0).max() > 5e-3, "the partner shakes the arm"
    assert runs[0].partner.phase == "shaking" and np.linalg.norm(runs[0].partner.force) > 0


def test_sawing_force_is_periodic_and_the_saw_stays_on_its_cut_line(make_sim) -> None:
    frequency = 0.8
    sim = make_sim("sawing", seed=2, saw_frequency_hz=frequency)
    saw: Sawing = sim.scenario  # type: ignore[assignment]
    steps = round((saw.start_s + 4 / frequency) / DT)
    pull, offsets, positions, phases, angles = [], [], [], [], []
    for _ in range(steps):
        sim.step(hold_start(sim))
        pull.append(float(sim.partner.force @ saw.direction))
        position, rotation = sim.arm.link_pose("saw")
        for point in saw.line_points:
            offset = position + rotation @ point - saw.origin
            offsets.append(np.linalg.norm(offset - (offset @ saw.direction) * saw.direction))
        positions.append(sim.partner.saw_position)
        phases.append(sim.partner.phase)
        angles.append(sim.q.copy())
    force = np.array(pull)
    start = round(saw.start_s / DT)
    period = round(1 / (frequency * DT))
    assert np.all(force[:start] == 0.0)
    cycles = force[start : start + 4 * period].reshape(4, period)
    assert np.all(cycles[:, 1 : period // 2] > 0.0), "the partner pulls in the first half"
    assert np.all(cycles[:, period // 2 :] == 0.0), "and is compliant in the second"
    spectrum = np.abs(np.fft.rfft(force[start:] - force[start:].mean()))
    peak_hz = np.fft.rfftfreq(force[start:].size, DT)[spectrum.argmax()]
    assert peak_hz == pytest.approx(frequency, rel=0.05)
    assert sim.partner.cycle == 3
    assert [phases[start + c * period + 10] for c in range(4)] == ["pull"] * 4
    assert [phases[start + c * period + period - 10] for c in range(4)] == ["relax"] * 4

    assert max(offsets) < 2e-3, "the guide keeps the saw on its cut line"
    travel = np.array(positions[start:])
    assert travel.max() > 0.005, "the partner moves the saw along the line"
    assert abs(travel[-1]) < travel.max() / 2, "and the robot pulls it back"
    motion = np.ptp(np.array(angles), axis=0)
    pitch, others = motion[[1, 3, 5]], motion[[0, 2, 4, 6]]
    assert others.max() < 0.1 * pitch.max(), "sawing moves mostly S1, E1, W1"


def test_below_1_khz_a_period_is_several_1_ms_physics_steps_with_the_command_held(
    make_sim,
) -> None:
    """At 500 Hz the arm lives through the same 1 ms physics as at 1 kHz: the same command
    held over two 1 ms steps gives the 1 kHz run's trajectory at every other step, exactly."""
    fast = make_sim("disturbance", seed=3)
    slow = make_sim("disturbance", seed=3, rate_hz=500.0)
    assert (slow.substeps, slow.dt, slow.period_s) == (2, 0.001, 0.002)
    commands = [np.full(7, 0.3 * np.sin(0.01 * n)) for n in range(1500)]  # through 3 s
    for n, command in enumerate(commands):
        fast.step(command)
        fast.step(command)
        slow.step(command)
        assert slow.steps == n + 1 and slow.physics_steps == 2 * (n + 1)
        np.testing.assert_array_equal(slow.q, fast.q)
    assert slow.sim_time == pytest.approx(fast.sim_time, abs=1e-12) and slow.sim_time == 3.0
    assert slow.partner.phase == "shaking" and np.any(slow.partner.force)


def test_above_1_khz_the_physics_steps_one_period_and_timeouts_count_in_periods(make_sim) -> None:
    sim = make_sim(limits=SafetyLimits(command_timeout_s=0.02), rate_hz=2000.0)
    assert (sim.substeps, sim.dt, sim.timeout_ticks) == (1, 0.0005, 40)
    q = run(sim, 2000, zero)
    assert np.abs(q - Q0).max() < 1e-3 and sim.sim_time == pytest.approx(1.0)
    sim.perturb("left_wrist", (0.0, 5.0, 0.0), (0.0, 0.0, 0.0), 0.01)
    run(sim, 19, zero)
    assert sim.perturbation_active
    run(sim, 1, zero)
    assert not sim.perturbation_active, "a 10 ms perturbation lasts 20 steps of 0.5 ms"
    for _ in range(40):
        sim.step(None)
    assert sim.mode == "safe" and sim.watchdog_trips == 1
    with pytest.raises(ValueError, match="rate"):
        ArmSim(rate_hz=10.0)


@pytest.mark.parametrize("rate_hz", [1000.0, 2000.0])  # one physics step per state
def test_the_command_channel_never_changes_faster_than_effort_rate_max(make_sim, rate_hz) -> None:
    """A torque step, a step back, then silence (the watchdog's hold takes over): on every
    physics step the channel (effort minus the gravity channel) moves at most rate x dt."""
    limits = SafetyLimits(effort_rate_max=[1000.0] * 4 + [300.0] * 3)
    sim = make_sim(limits=limits, rate_hz=rate_hz)
    step = np.array(limits.effort_rate_max) * sim.dt
    commands = [np.zeros(7)] * 50 + [np.array([30.0, -30.0, 10.0, 10.0, 8.0, -8.0, 3.0])] * 100
    commands += [np.array([-30.0, 30.0, -10.0, -10.0, -8.0, 8.0, -3.0])] * 100 + [None] * 100
    channel = np.zeros(7)
    reached = np.zeros(7, dtype=bool)
    for command in commands:
        gravity = sim.arm.gravity_torques(sim.q)  # the gravity channel of the next step
        sim.step(command)
        now = sim.effort - gravity
        # 1e-9: gravity recomputed here, not the sim's own array
        assert np.all(np.abs(now - channel) <= step + 1e-9)
        if command is not None:
            reached |= np.isclose(now, command)
        channel = now
    assert reached.all(), "every joint reached the commanded step (the limit only delays it)"
    assert sim.mode == "safe" and sim.watchdog_trips == 1


def test_the_stability_guard_bound_holds_in_the_simulator(make_sim) -> None:
    """W2 under a sampled damping D: what the guard accepts (D T / I_min just under 2) settles,
    a D above the simulator's own limit (2 I / T at the real W2 inertia) rings. The joints'
    own damping is off here: the sim applies it explicitly, which would take part of the
    margin (docs/controller.md "Stability guard")."""

    def run_w2(damping: float) -> float:
        sim = make_sim()
        sim.arm.damping = np.zeros(7)
        gains = DAMPING.copy()
        gains[6] = damping
        sim.arm.reset(Q0, [0.0] * 6 + [0.5])  # W2 spinning at 0.5 rad/s
        sim.q, sim.qd = sim.arm.state()
        for _ in range(300):
            sim.step(STIFFNESS * (Q0 - sim.q) - gains * sim.qd)
        return float(abs(sim.qd[6]))

    accepted = 0.99 * 2.0 * JOINT_INERTIA_MIN[6] / 0.001
    inertia = 1.0 / np.linalg.inv(make_sim().arm.mass_matrix(Q0))[6, 6]
    assert run_w2(accepted) < 1e-3, "the guard's largest D settles within 0.3 s"
    # Rings instead of settling: up to the limit cycle the robot's 1 Nm/ms torque-rate limit
    # leaves (an alternating torque of +-0.5 Nm), ~0.25 rad/s.
    assert run_w2(1.1 * 2.0 * inertia / 0.001) > 0.1, "above 2 I / T it rings"
