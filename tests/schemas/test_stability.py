"""The stability guard's arithmetic (schemas.stability), on the paper's presets and edges."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas.presets import preset
from schemas.robot import JOINT_INERTIA_MIN
from schemas.stability import DAMPING_RATIO_MAX, damping_refusal, peak_damping


@pytest.mark.parametrize("rate_hz", [500.0, 1000.0, 2000.0])
def test_the_paper_presets_pass_from_500_hz_up(rate_hz: float) -> None:
    for name in ("disturbance", "sawing"):
        g = preset(name)
        assert damping_refusal(g.eta, g.k_max, 1.0 / rate_hz) is None


def test_at_250_hz_the_presets_damping_is_refused_naming_joint_and_field() -> None:
    g = preset("disturbance")
    refusal = damping_refusal(g.eta, g.k_max, 0.004)
    assert refusal is not None
    field, reason = refusal
    assert field == "eta.2" and "joint e0" in reason and "250 Hz" in reason  # E0: D T / I 2.5


def test_the_bound_is_d_t_over_i_equal_2() -> None:
    period = 0.001
    k_max = [400.0] * 7
    at_bound = [DAMPING_RATIO_MAX * i / period / math.sqrt(400.0) for i in JOINT_INERTIA_MIN]
    assert damping_refusal([e * 0.999 for e in at_bound], k_max, period) is None
    for joint in range(7):
        eta = [e * 0.999 for e in at_bound]
        eta[joint] = at_bound[joint] * 1.001
        refusal = damping_refusal(eta, k_max, period)
        assert refusal is not None and refusal[0] == f"eta.{joint}"


def test_the_peak_along_a_smoothed_change_is_found() -> None:
    # eta falls 1 -> 0.1 while K_max rises 1 -> 400: both ends give 1 and 2, the middle ~4.9.
    samples = np.linspace(0.0, 1.0, 100_001)
    brute = max((1.0 - 0.9 * w) * math.sqrt(1.0 + 399.0 * w) for w in samples)
    assert peak_damping(1.0, 1.0, 0.1, 400.0) == pytest.approx(brute, rel=1e-6)
    assert brute > 2.4
    assert peak_damping(1.0, 100.0, 2.0, 200.0) == 2.0 * math.sqrt(200.0)  # monotonic: an end
    # W2 (I = 0.00076): the end points pass at 1 kHz (D T / I = 1.3), the way there does not.
    start = ([0.05] * 6 + [1.0], [200.0] * 6 + [1.0])
    eta, k_max = [0.05] * 6 + [0.05], [200.0] * 6 + [400.0]
    assert damping_refusal(eta, k_max, 0.001) is None
    refusal = damping_refusal(eta, k_max, 0.001, start)
    assert refusal is not None and refusal[0] == "eta.6" and "on the way" in refusal[1]
