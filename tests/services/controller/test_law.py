"""The pure law against Algorithm 1, tick by tick, with the arithmetic written out."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.law import ReferenceLaw, recorded_inputs
from schemas import preset
from schemas.messages import Tank
from schemas.robot import NEUTRAL_POSE
from services.controller.law import BiomimeticLaw

Q0 = list(NEUTRAL_POSE)


def offset(joint: int, by: float) -> list[float]:
    q = list(Q0)
    q[joint] -= by  # e = q0 - q = +by on that joint
    return q


def velocity(joint: int, value: float) -> list[float]:
    v = [0.0] * 7
    v[joint] = value
    return v


def test_disturbance_first_two_ticks_by_hand() -> None:
    # disturbance: pi=1.3 delta=0.01 alpha=8 beta[S0]=1.0 a=0.1 b=10 K in [5, 200]; eta = 1.5 here
    law = BiomimeticLaw(preset("disturbance").model_copy(update={"eta": [1.5] * 7}))

    # tick 1: S0 is 0.1 rad short of q0 and moving at +0.5 rad/s, so e = 0.1, e_dot = -0.5
    out = law.step(offset(0, 0.1), velocity(0, 0.5))
    eps = 1.3 * (0.1 + 0.01 * -0.5)  # = 0.1235
    gamma = 0.1 / (1 + 10 * 0.1235)  # = 0.044742729...
    u = 0 + 8 * 0.1235 - math.exp(-0.1235) * 0  # = 0.988 (u0 = 0)
    k = max(5.0, 0 + 1.0 * 0.1235 - gamma)  # 0.0788 clamps up to K_min = 5
    d = 1.5 * math.sqrt(5.0)
    tau = u + k * 0.1 + d * -0.5  # = 0.988 + 0.5 - 1.67705 = -0.18905
    assert out.sliding_error[0] == pytest.approx(eps, rel=1e-12)
    assert out.gamma[0] == pytest.approx(gamma, rel=1e-12)
    assert out.feedforward[0] == pytest.approx(u, rel=1e-12)
    assert out.stiffness[0] == 5.0
    assert out.damping[0] == pytest.approx(d, rel=1e-12)
    assert out.torque[0] == pytest.approx(tau, rel=1e-12)
    assert tau == pytest.approx(-0.189050983, abs=1e-9)
    # every other joint sits at q0: eps = 0, gamma = a, K clamps to K_min, u = 0, tau = 0
    for j in range(1, 7):
        assert out.sliding_error[j] == 0.0
        assert out.gamma[j] == pytest.approx(0.1)
        assert out.stiffness[j] == 5.0
        assert out.torque[j] == 0.0

    # tick 2: same offset, at rest: e = 0.1, e_dot = 0
    out = law.step(offset(0, 0.1), velocity(0, 0.0))
    eps2 = 1.3 * 0.1  # = 0.13
    assert out.sliding_error[0] == pytest.approx(eps2, rel=1e-12)
    gamma2 = 0.1 / (1 + 10 * 0.13)  # = 0.0434782...
    u2 = u + 8 * 0.13 - math.exp(-0.13) * u  # = 0.988 + 1.04 - 0.867558 = 1.160442
    k2 = 5.0 + 1.0 * 0.13 - gamma2  # = 5.0865217
    tau2 = u2 + k2 * 0.1 + 1.5 * math.sqrt(k2) * 0.0
    assert out.feedforward[0] == pytest.approx(u2, rel=1e-12)
    assert u2 == pytest.approx(1.160441714, abs=1e-9)
    assert out.stiffness[0] == pytest.approx(k2, rel=1e-12)
    assert out.torque[0] == pytest.approx(tau2, rel=1e-12)


def test_sawing_first_tick_by_hand() -> None:
    # sawing: pi=1.3 delta=0.008 alpha=5 beta[E1]=0.2 a=0.6 b=12 K in [5, 100] eta[E1]=0.6
    law = BiomimeticLaw(preset("sawing"), Q0)
    eta = preset("sawing").eta[3]
    # E1 (index 3) is 0.2 rad beyond q0 (e = -0.2), moving back at -1 rad/s (e_dot = +1)
    out = law.step(offset(3, -0.2), velocity(3, -1.0))
    eps = 1.3 * (-0.2 + 0.008 * 1.0)  # = -0.2496
    gamma = 0.6 / (1 + 12 * 0.2496)  # = 0.150421...
    u = 0 + 5 * eps  # = -1.248 (relaxation term is exp(-|eps|) * 0 = 0)
    k = max(5.0, 0 + 0.2 * 0.2496 - gamma)  # clamps to K_min
    tau = u + k * -0.2 + eta * math.sqrt(k) * 1.0
    assert out.sliding_error[3] == pytest.approx(eps, rel=1e-12)
    assert out.gamma[3] == pytest.approx(gamma, rel=1e-12)
    assert out.feedforward[3] == pytest.approx(-1.248, rel=1e-12)
    assert out.stiffness[3] == 5.0
    assert out.torque[3] == pytest.approx(tau, rel=1e-12)


def test_zero_sliding_error_forgets_feedforward_and_lowers_stiffness_by_a_per_tick() -> None:
    gains = preset("disturbance")
    law = BiomimeticLaw(gains)
    for _ in range(300):  # push S1 off q0 until K has grown well above K_min
        out = law.step(offset(1, 0.3), velocity(1, 0.0))
    k = out.stiffness[1]
    assert k > 20.0
    out = law.step(Q0, [0.0] * 7)  # eps = 0: u <- u - exp(0) u = 0, K <- K - a
    assert out.feedforward == [0.0] * 7
    assert out.stiffness[1] == pytest.approx(k - gains.a, rel=1e-12)
    ticks = 1
    while out.stiffness[1] > gains.k_min[1]:
        previous = out.stiffness[1]
        out = law.step(Q0, [0.0] * 7)
        ticks += 1
        assert out.stiffness[1] == pytest.approx(max(previous - gains.a, gains.k_min[1]), rel=1e-12)
    assert ticks == math.ceil((k - gains.k_min[1]) / gains.a - 1e-9)


def test_null_q_desired_needs_a_latched_posture() -> None:
    gains = preset("sawing").model_copy(update={"q_desired": None})
    law = BiomimeticLaw(gains)
    with pytest.raises(RuntimeError, match="no desired posture"):
        law.step(Q0, [0.0] * 7)
    law.latch([0.1] * 7)
    assert law.step([0.1] * 7, [0.0] * 7).error == [0.0] * 7
    law.reset()
    assert law.q_desired is None


def test_reset_returns_to_k0_u0() -> None:
    law = BiomimeticLaw(preset("disturbance"))
    law.step(offset(0, 0.2), velocity(0, 0.0))
    law.reset()
    assert law.stiffness == [0.0] * 7
    assert law.feedforward == [0.0] * 7


angles = st.lists(st.floats(-4.0, 4.0), min_size=7, max_size=7)
speeds = st.lists(st.floats(-50.0, 50.0), min_size=7, max_size=7)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.tuples(angles, speeds), min_size=1, max_size=30),
    st.sampled_from(["disturbance", "sawing"]),
)
def test_stiffness_stays_in_range_and_torque_is_finite(
    trajectory: list[tuple[list[float], list[float]]], name: str
) -> None:
    gains = preset(name)
    law = BiomimeticLaw(gains)
    for q, qd in trajectory:
        out = law.step(q, qd)
        for j in range(7):
            assert gains.k_min[j] <= out.stiffness[j] <= gains.k_max[j]
            assert math.isfinite(out.torque[j])


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(angles, speeds), min_size=1, max_size=20), st.floats(5.0, 150.0))
def test_gains_swap_keeps_state_clamped_into_the_new_range(
    trajectory: list[tuple[list[float], list[float]]], new_kmax: float
) -> None:
    law = BiomimeticLaw(preset("disturbance"))
    for q, qd in trajectory:
        law.step(q, qd)
    k_before, u_before = law.stiffness, law.feedforward
    law.configure(preset("sawing").model_copy(update={"k_max": [new_kmax] * 7}))
    assert law.feedforward == u_before
    assert law.stiffness == [min(max(k, 5.0), new_kmax) for k in k_before]


# --- the law at any rate -------------------------------------------------------------------

RATES_HZ = (250.0, 500.0, 1000.0, 2000.0)


def test_the_paper_period_is_bit_identical_to_the_literal_algorithm_1() -> None:
    gains = preset("sawing")
    ours = BiomimeticLaw(gains, NEUTRAL_POSE)
    default = BiomimeticLaw(gains, NEUTRAL_POSE)
    reference = ReferenceLaw(gains, list(NEUTRAL_POSE))
    for q, qd in recorded_inputs(3000):
        out = ours.step(q, qd, 1.0 / 1000.0)  # what the runner passes at --rate 1000
        assert default.step(q, qd).torque == out.torque
        expected = reference.step(q, qd)
        for name, values in expected.items():
            assert getattr(out, name) == values, name  # ==, not approx: the same arithmetic


def hold(law: BiomimeticLaw, e: float, rate_hz: float, seconds: float) -> None:
    """Hold S1 at a constant posture error ``e`` (so a constant eps) for ``seconds``."""
    for _ in range(round(seconds * rate_hz)):
        law.step(offset(1, e), [0.0] * 7, 1.0 / rate_hz)


@pytest.mark.parametrize(("e", "beta"), [(0.05, 1.0), (0.2, 1.0), (2.5, 0.1)])
def test_a_constant_error_held_for_one_second_gives_the_same_k_and_u_at_any_rate(
    e: float, beta: float
) -> None:
    # S1: alpha 8, a 0.1, b 10; beta and K_max such that one second never reaches K_max.
    # e = 2.5 rad: eps = 3.25, the relaxation c = 0.96 per paper tick (u settles in ~0.1 s).
    gains = preset("disturbance").model_copy(update={"beta": [beta] * 7, "k_max": [500.0] * 7})
    results = {}
    for rate in RATES_HZ:
        law = BiomimeticLaw(gains)
        hold(law, e, rate, 1.0 / rate)  # one tick: K^0 = 0 clamps up to K_min
        k_start = law.stiffness[1]
        hold(law, e, rate, 1.0)
        results[rate] = (law.stiffness[1] - k_start, law.feedforward[1])
    eps = 1.3 * e
    per_tick = beta * eps - 0.1 / (1.0 + 10.0 * eps)  # beta |eps| - gamma, per 1 ms
    settled = 8.0 * eps / math.exp(-eps)  # u* = alpha eps / (1 - c)
    assert results[1000.0][0] == pytest.approx(1000 * per_tick, rel=1e-9)
    for rate, (delta_k, u) in results.items():
        assert delta_k == pytest.approx(results[1000.0][0], rel=0.01), rate
        assert u == pytest.approx(settled, rel=0.01), rate
        assert u == pytest.approx(results[1000.0][1], rel=0.01), rate


def test_naively_scaling_eq_15_by_the_period_diverges_where_the_exact_step_settles() -> None:
    # The naive step u <- u + r (alpha eps - exp(-|eps|) u) has relaxation factor
    # 1 - r exp(-|eps|), about 1 - r for small eps: -3 at 250 Hz. The exact one is c^r.
    gains = preset("disturbance")
    law = BiomimeticLaw(gains)
    r, eps = 4.0, 1.3 * 0.01
    naive = 0.0
    for _ in range(250):
        naive = naive + r * (8.0 * eps - math.exp(-eps) * naive)
        law.step(offset(1, 0.01), [0.0] * 7, 0.004)
    assert abs(naive) > 1e6
    assert law.feedforward[1] == pytest.approx(8.0 * eps / math.exp(-eps), rel=1e-9)


def test_a_wandering_error_gives_the_same_k_and_u_trajectory_at_any_rate() -> None:
    """A smooth eps(t) sampled at each rate: K(t) and u(t) agree with the 2 kHz run."""
    gains = preset("disturbance")
    trajectories = {}
    for rate in RATES_HZ:
        law = BiomimeticLaw(gains)
        samples = {}
        n = round(3.0 * rate)
        for i in range(n + 1):
            t = i / rate
            e = 0.25 * math.sin(2.0 * math.pi * 0.7 * t) + 0.1 * math.sin(2.0 * math.pi * 1.9 * t)
            e_dot = 0.25 * 2.0 * math.pi * 0.7 * math.cos(
                2.0 * math.pi * 0.7 * t
            ) + 0.1 * 2.0 * math.pi * 1.9 * math.cos(2.0 * math.pi * 1.9 * t)
            out = law.step(offset(3, e), velocity(3, -e_dot), 1.0 / rate)
            if i % round(rate / 10) == 0:  # every 100 ms
                samples[round(t, 3)] = (out.stiffness[3], out.feedforward[3])
        trajectories[rate] = samples
    finest = trajectories[2000.0]
    for rate, samples in trajectories.items():
        for t, (k, u) in samples.items():
            k_ref, u_ref = finest[t]
            assert abs(k - k_ref) <= max(2.0, 0.05 * k_ref), (rate, t, k, k_ref)
            assert u == pytest.approx(u_ref, rel=0.05, abs=0.05), (rate, t)


@settings(max_examples=100, deadline=None)
@given(
    st.lists(st.tuples(angles, speeds), min_size=1, max_size=30),
    st.floats(1e-4, 0.02),
    st.sampled_from(["disturbance", "sawing"]),
)
def test_at_any_period_stiffness_stays_in_range_and_feedforward_is_finite(
    trajectory: list[tuple[list[float], list[float]]], period_s: float, name: str
) -> None:
    gains = preset(name)
    law = BiomimeticLaw(gains)
    for q, qd in trajectory:
        out = law.step(q, qd, period_s)
        for j in range(7):
            assert gains.k_min[j] <= out.stiffness[j] <= gains.k_max[j]
            assert math.isfinite(out.feedforward[j]) and math.isfinite(out.torque[j])
        assert out.period_s == period_s


def test_the_exact_step_at_its_limits() -> None:
    law = BiomimeticLaw(preset("disturbance"))
    law.step(offset(0, 0.3), [0.0] * 7, 0.002)
    out = law.step(list(Q0), [0.0] * 7, 0.002)  # eps = 0: c = 0, u is forgotten at once
    assert out.feedforward == [0.0] * 7
    # |eps| beyond 745: exp(-|eps|) underflows to 0, c = 1: u learns r ticks' worth.
    law = BiomimeticLaw(preset("disturbance").model_copy(update={"delta": 0.0}))
    out = law.step(offset(0, 600.0), [0.0] * 7, 0.002)
    assert out.feedforward[0] == pytest.approx(2.0 * 8.0 * 1.3 * 600.0, rel=1e-12)


# --- the energy tank -------------------------------------------------------------------------


def recompute_tank(
    outputs: list, velocities: list[list[float]], initial: float, tank: Tank
) -> list[float]:
    """The tank's level after each tick, from the published e, e_dot, K, D, u and q_dot alone
    (docs/controller.md "Energy tank"), written out independently of the law."""
    levels, level = [], initial
    k_prev, d_prev = [0.0] * 7, [0.0] * 7
    for out, qd in zip(outputs, velocities, strict=True):
        t = out.period_s
        inflow = outflow = 0.0
        for j in range(7):
            e, e_dot, k = out.error[j], out.error_rate[j], out.stiffness[j]
            inflow += d_prev[j] * e_dot**2 * t
            delta_k = k - k_prev[j]
            if delta_k > 0:
                outflow += 0.5 * delta_k * e**2
            else:
                inflow -= 0.5 * delta_k * e**2
            power = out.feedforward[j] * qd[j] * t
            if power > 0:
                outflow += power
            else:
                inflow -= power
        level = min(max(level + inflow - outflow, 0.0), tank.capacity_j)
        levels.append(level)
        k_prev, d_prev = out.stiffness, out.damping
    return levels


@pytest.mark.parametrize("period_s", [0.001, 0.002])
def test_the_tank_level_is_what_anyone_recomputes_from_the_published_values(
    period_s: float,
) -> None:
    tank = Tank(capacity_j=5.0, initial_j=2.0, floor_j=0.2)
    law = BiomimeticLaw(preset("sawing").model_copy(update={"tank": tank}), NEUTRAL_POSE)
    inputs = recorded_inputs(4000)
    outputs = [law.step(q, qd, period_s) for q, qd in inputs]
    levels = recompute_tank(outputs, [qd for _, qd in inputs], 2.0, tank)
    for out, level in zip(outputs, levels, strict=True):
        assert out.tank_level_j == pytest.approx(level, rel=1e-9, abs=1e-12)
    assert min(levels) >= tank.floor_j - 1e-9, "only K_min's own rise may go below the floor"
    assert any(o.tank_outflow_j for o in outputs) and any(o.tank_inflow_j for o in outputs)


def test_with_the_tank_the_law_never_gives_the_arm_more_energy_than_the_tank_held() -> None:
    """A pumping partner: it moves every joint 0.3 rad at 0.5 Hz, so the law stiffens and
    learns u in phase with the motion. Without a tank the law then does net positive work on
    the arm (it pumps energy into it); with one its cumulative work sum tau . q_dot T stays
    below the tank's initial energy (passivity: the rest it paid came from what its damping
    took from the arm)."""
    gains = preset("disturbance")
    gains = gains.model_copy(update={"eta": [e * 0.1 for e in gains.eta]})
    tank = Tank(capacity_j=1.0, initial_j=1.0, floor_j=0.1)
    work: dict[bool, list[float]] = {}
    for with_tank in (False, True):
        law = BiomimeticLaw(gains.model_copy(update={"tank": tank if with_tank else None}))
        total, trace = 0.0, []
        w = 2.0 * math.pi * 0.5
        for n in range(10_000):
            t = n * 0.001
            q = [q0 - 0.3 * math.sin(w * t) for q0 in NEUTRAL_POSE]
            qd = [-0.3 * w * math.cos(w * t)] * 7
            out = law.step(q, qd)
            total += sum(tau * v for tau, v in zip(out.torque, qd, strict=True)) * 0.001
            trace.append(total)
        work[with_tank] = trace
    assert max(work[False]) > 20.0 * tank.initial_j, "without the tank the law pumps"
    assert max(work[True]) <= tank.initial_j + 0.05, "with it the law stays passive"


def test_at_the_floor_k_may_not_rise_u_may_not_inject_and_k_may_always_fall() -> None:
    tank = Tank(capacity_j=0.5, initial_j=0.5, floor_j=0.1)
    gains = preset("disturbance").model_copy(update={"tank": tank})
    law, free = BiomimeticLaw(gains), BiomimeticLaw(preset("disturbance"))
    for _ in range(300):  # S1 held 0.3 rad off: K would climb to K_max
        out = law.step(offset(1, 0.3), [0.0] * 7)
        unlimited = free.step(offset(1, 0.3), [0.0] * 7)
    assert law.tank_depleted and law.limited
    assert out.tank_level_j == pytest.approx(tank.floor_j, abs=1e-12)
    held = out.stiffness[1]
    assert 5.0 < held < 20.0 < unlimited.stiffness[1]  # ~116 without a tank
    # The first tick's K^0 = 0 -> K_min = 5 costs 1/2 5 0.3^2 = 0.225 J (always paid); what is
    # left above the floor, 0.175 J, pays 1/2 dK e^2 beyond K_min: dK = 3.9 Nm/rad at most.
    assert held == pytest.approx(5.0 + 2 * (0.5 - 0.225 - tank.floor_j) / 0.3**2, rel=1e-9)
    # S1 moving towards q0, where u pushes it (u q_dot > 0): u may inject only what the tank
    # took in this tick (the damping's dissipation), so the level stays at the floor.
    moving = velocity(1, 0.5)
    out = law.step(offset(1, 0.3), moving)
    assert out.tank_level_j == pytest.approx(tank.floor_j, abs=1e-12)
    assert out.tank_outflow_j == pytest.approx(out.tank_inflow_j, rel=1e-9)
    assert out.feedforward[1] < 0.5 * free.step(offset(1, 0.3), moving).feedforward[1]
    for _ in range(2000):  # back at q0: K falls by a per tick, freely
        out = law.step(list(Q0), [0.0] * 7)
    assert out.stiffness[1] == 5.0 and not law.limited
