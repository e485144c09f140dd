"""Cost of one control tick: the project's law against a literal transcription of Algorithm 1.

All run in this process on the same recorded inputs (seven joints, the sawing preset, a
posture error that wanders like a held arm's), timed tick by tick and interleaved: every
tick runs the project's law, the law with the energy tank (``Gains.tank``, its own path) and
the reference, in an order that rotates so none always runs with a warm cache. The garbage collector is off while timing, as in the
controller (``bioimp.runtime.realtime.acquire_realtime`` freezes it). Both return the same nine
vectors, and the benchmark checks they agree.
"""

from __future__ import annotations

import gc
import math
import time
from typing import Any

from bench.report import ratio, tails_us
from schemas.messages import Gains, Tank
from schemas.presets import preset
from schemas.robot import N_JOINTS, NEUTRAL_POSE
from services.controller.law import BiomimeticLaw

TARGET_RATIO = 1.0
AIM_RATIO = 0.5


class ReferenceLaw:
    """Algorithm 1 as the paper writes it: one list per vector, one line per equation."""

    def __init__(self, gains: Gains, q_desired: list[float]) -> None:
        n = len(q_desired)
        gains = gains.for_joints(n)  # one value per vector stands for every joint
        self.K = [0.0] * n  # line 1: K^0 = 0
        self.D = [0.0] * n  # line 1: D^0 = 0
        self.u = [0.0] * n  # line 2: u^0 = 0
        self.pi, self.delta, self.a, self.b = gains.pi, gains.delta, gains.a, gains.b  # line 3
        self.alpha, self.beta = list(gains.alpha), list(gains.beta)  # line 4
        self.k_min, self.k_max = list(gains.k_min), list(gains.k_max)  # line 5
        self.eta = list(gains.eta)
        self.q0, self.qd0 = list(q_desired), list(gains.qd_desired)

    def step(self, q: list[float], qd: list[float]) -> dict[str, list[float]]:
        n = len(q)
        e = [self.q0[i] - q[i] for i in range(n)]  # (4)
        e_dot = [self.qd0[i] - qd[i] for i in range(n)]  # (4)
        eps = [self.pi * (e[i] + self.delta * e_dot[i]) for i in range(n)]  # (8)
        gamma = [self.a / (1.0 + self.b * abs(eps[i])) for i in range(n)]  # (16)
        self.u = [  # (15)
            self.u[i] + self.alpha[i] * eps[i] - math.exp(-abs(eps[i])) * self.u[i]
            for i in range(n)
        ]
        k = [self.K[i] + self.beta[i] * abs(eps[i]) - gamma[i] for i in range(n)]  # (17)
        self.K = [min(max(k[i], self.k_min[i]), self.k_max[i]) for i in range(n)]  # (18)
        self.D = [self.eta[i] * math.sqrt(self.K[i]) for i in range(n)]
        tau = [self.u[i] + self.K[i] * e[i] + self.D[i] * e_dot[i] for i in range(n)]  # (2)
        return {
            "error": e,
            "error_rate": e_dot,
            "sliding_error": eps,
            "gamma": gamma,
            "feedforward": list(self.u),
            "stiffness": list(self.K),
            "damping": list(self.D),
            "torque": tau,
            "q_desired": list(self.q0),
        }


def recorded_inputs(ticks: int) -> list[tuple[list[float], list[float]]]:
    """A posture error of a few centiradians that drifts and shakes, as a held arm's does."""
    out = []
    for t in range(ticks):
        s = t * 1e-3
        q = [
            q0 + 0.03 * math.sin(2.0 * math.pi * 0.7 * s + j) + 0.002 * math.sin(97.0 * s * (j + 1))
            for j, q0 in enumerate(NEUTRAL_POSE)
        ]
        qd = [
            0.03 * 2.0 * math.pi * 0.7 * math.cos(2.0 * math.pi * 0.7 * s + j)
            + 0.002 * 97.0 * (j + 1) * math.cos(97.0 * s * (j + 1))
            for j in range(N_JOINTS)
        ]
        out.append((q, qd))
    return out


def max_disagreement(ticks: int = 2000) -> float:
    """Largest |difference| between the two laws over every output of ``ticks`` ticks."""
    gains = preset("sawing")
    law = BiomimeticLaw(gains, NEUTRAL_POSE)
    ref = ReferenceLaw(gains, list(NEUTRAL_POSE))
    worst = 0.0
    for q, qd in recorded_inputs(ticks):
        ours = law.step(q, qd)
        theirs = ref.step(q, qd)
        for name, values in theirs.items():
            for a, b in zip(getattr(ours, name), values, strict=True):
                worst = max(worst, abs(a - b))
    return worst


def measure(ticks: int) -> dict[str, Any]:
    gains = preset("sawing")
    law = BiomimeticLaw(gains, NEUTRAL_POSE)
    # A tank that never empties on these inputs would leave its cut untimed: this one does
    # (the recorded wander drains a small tank within a second), so both passes are timed.
    tanked = BiomimeticLaw(gains.model_copy(update={"tank": Tank(capacity_j=1.0, initial_j=1.0)}))
    tanked.latch(NEUTRAL_POSE)
    ref = ReferenceLaw(gains, list(NEUTRAL_POSE))
    inputs = recorded_inputs(min(ticks, 20_000))
    steps = (law.step, tanked.step, ref.step)
    clock = time.perf_counter_ns
    timings = ([0] * ticks, [0] * ticks, [0] * ticks)
    for q, qd in inputs[:2000]:  # warm all up: caches, branch predictors, CPU frequency
        for step in steps:
            step(q, qd)
    gc.collect()
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        n_inputs = len(inputs)
        for t in range(ticks):
            q, qd = inputs[t % n_inputs]
            first = t % 3
            for k in (first, (first + 1) % 3, (first + 2) % 3):
                t0 = clock()
                steps[k](q, qd)
                timings[k][t] = clock() - t0
    finally:
        if gc_was_enabled:
            gc.enable()
    clock_cost = min(-clock() + clock() for _ in range(1000))
    law_tails = tails_us(timings[0])
    tank_tails = tails_us(timings[1])
    ref_tails = tails_us(timings[2])
    return {
        "ticks": ticks,
        "joints": N_JOINTS,
        "law": law_tails,
        "tank": tank_tails,
        "reference": ref_tails,
        "ratio_p50": ratio(law_tails["p50_us"], ref_tails["p50_us"]),
        "ratio_p99": ratio(law_tails["p99_us"], ref_tails["p99_us"]),
        "tank_ratio_p50": ratio(tank_tails["p50_us"], ref_tails["p50_us"]),
        "tank_ratio_p99": ratio(tank_tails["p99_us"], ref_tails["p99_us"]),
        "tank_limited": tanked.limited,
        "target_ratio": TARGET_RATIO,
        "aim_ratio": AIM_RATIO,
        "clock_overhead_ns": clock_cost,
        "max_disagreement": max_disagreement(),
    }


def rows(result: dict[str, Any]) -> list[tuple[str, Any, str]]:
    law, ref, tank = result["law"], result["reference"], result["tank"]
    return [
        ("law.step p50 us", law["p50_us"], f"{result['ticks']} ticks, 7 joints"),
        ("law.step p99 us", law["p99_us"], ""),
        ("law + tank p50 us", tank["p50_us"], "Gains.tank set: the tank's own path"),
        ("law + tank p99 us", tank["p99_us"], ""),
        ("reference p50 us", ref["p50_us"], "literal Algorithm 1, same process"),
        ("reference p99 us", ref["p99_us"], ""),
        ("ratio p50", result["ratio_p50"], f"target <= {TARGET_RATIO}x, aim {AIM_RATIO}x"),
        ("ratio p99", result["ratio_p99"], ""),
        ("law + tank ratio p50", result["tank_ratio_p50"], f"target <= {TARGET_RATIO}x"),
        ("law + tank ratio p99", result["tank_ratio_p99"], ""),
        ("max disagreement", result["max_disagreement"], "every output, 2000 ticks"),
    ]
