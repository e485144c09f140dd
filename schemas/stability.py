"""The stability guard: gains whose sampled damping would make a joint unstable are refused.

A joint of inertia I under the law's damping D = eta sqrt(K), sampled every T and held
between samples (the robot holds each command for a period), has the velocity map
v <- (1 - D T / I) v: with D T / I >= 2 its velocity flips sign and grows every period, the
arm rings at half the control rate (docs/controller.md "Stability guard"). So every joint
needs eta_i sqrt(K_max_i) T / I_i < 2, with I_i the smallest inertia the joint can see (the
robot description's ``inertia_min``; Baxter's figures ``JOINT_INERTIA_MIN`` by default) and T
the controller's period. During a smoothed change eta and K_max
move together from the applied values to the target's, and eta sqrt(K_max) can peak between
them (eta falling while K_max rises), so the path is checked too.

Pure: no I/O, no pybullet; the supervisor and the controller both call ``damping_refusal``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Final

from schemas.robot import JOINT_INERTIA_MIN, JOINT_SUFFIXES

DAMPING_RATIO_MAX: Final = 2.0
"""D T / I at which a sampled damping loop is unstable (a pole at -1)."""


def peak_damping(eta0: float, k0: float, eta1: float, k1: float) -> float:
    """max over w in [0, 1] of eta(w) sqrt(K(w)), both moving linearly from (eta0, k0) to
    (eta1, k1): the endpoints or where d(eta^2 K)/dw = 0."""
    best = max(eta0 * math.sqrt(k0), eta1 * math.sqrt(k1))
    d_eta, d_k = eta1 - eta0, k1 - k0
    if d_eta != 0.0 and d_k != 0.0:
        w = -(2.0 * d_eta * k0 + eta0 * d_k) / (3.0 * d_eta * d_k)
        if 0.0 < w < 1.0:
            eta, k = eta0 + w * d_eta, k0 + w * d_k
            best = max(best, eta * math.sqrt(max(k, 0.0)))
    return best


def damping_refusal(
    eta: Sequence[float],
    k_max: Sequence[float],
    period_s: float,
    start: tuple[Sequence[float], Sequence[float]] | None = None,
    inertia_min: Sequence[float] = JOINT_INERTIA_MIN,
    names: Sequence[str] = JOINT_SUFFIXES,
) -> tuple[str, str] | None:
    """(field, reason) for the first joint whose damping would be unstable at ``period_s``,
    or None. ``start``: the (eta, k_max) in force, when the change moves there smoothly;
    ``inertia_min`` and ``names``: the arm's (Baxter's by default)."""
    for i, (e, k, inertia) in enumerate(zip(eta, k_max, inertia_min, strict=True)):
        d = e * math.sqrt(k) if start is None else peak_damping(start[0][i], start[1][i], e, k)
        ratio = d * period_s / inertia
        if ratio >= DAMPING_RATIO_MAX:
            limit = DAMPING_RATIO_MAX * inertia / period_s
            on_the_way = "" if start is None else " on the way from the gains in force"
            return (
                f"eta.{i}",
                f"joint {names[i]}: damping eta sqrt(K_max) = {d:.3g} Nm s/rad"
                f"{on_the_way} would be unstable at {1.0 / period_s:g} Hz: D T / I = "
                f"{ratio:.2f} >= {DAMPING_RATIO_MAX:g} with I = {inertia:g} kg m^2; "
                f"keep D below {limit:.3g} (lower eta[{i}] or k_max[{i}], or run faster)",
            )
    return None
