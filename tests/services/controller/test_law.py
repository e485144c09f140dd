"""The pure law against Algorithm 1, tick by tick, with the arithmetic written out."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from schemas import preset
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
