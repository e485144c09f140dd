"""The paper's claims as measurements with thresholds, each passing or failing on a recording.

Every threshold is a named constant with the reason for its value. They come from the law's
own numbers (the preset gains) and the paper's figures, not from what one run happened to
give, and each is chosen so that a law that does not adapt (beta = 0: K stays at K_min) fails
D1 and S1 by a wide margin.

Why K moves at all: per 1 ms tick, K <- K + beta|eps| - a/(1 + b|eps|). K grows only while
beta|eps| exceeds the forgetting term, i.e. while |eps| is above the root of
beta|eps|(1 + b|eps|) = a, and at eps = 0 it falls by a per tick (1000 a per second).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bioimp.experiments.analysis import (
    JOINTS,
    SAWING_JOINTS,
    SAWING_OTHERS,
    Cycle,
    Performance,
    Window,
    between,
    contact_window,
    dominant_frequency,
    proximal,
    sawing_cycles,
    span,
    wrist,
)
from bioimp.experiments.recording import Recording
from schemas.messages import Gains

# --- disturbance ------------------------------------------------------------------------

D1_LEFT_MARGIN = 1.0
"""Nm/rad (20 % of K_min = 5): K "leaves K_min" once it is this far above it; far above
float noise, far below what one second of shaking adds."""
D1_RISE_MAX_S = 1.5
"""s. Fig. 3 shows K climbing as soon as the arm is pushed off its posture. K grows once
|eps| passes the law's threshold (0.06 for S0/S1, 0.02 for E1, 0.12 for E0 with beta = 0.4),
and the partner's push gets there within its own rise time: its force fades in over 0.5 s and
its slowest components (0.2-0.3 Hz) need about a quarter period, ~1 s, to load a joint fully.
A joint still at K_min 1.5 s into the shaking has not reacted "within a short time"."""
D1_MEAN_FACTOR = 3.0
"""K stays "well above" K_min: its mean over the shaking after the rise is >= 3 K_min ..."""
D1_HELD_FACTOR = 2.0
D1_HELD_FRACTION = 0.5
"""... and K >= 2 K_min during at least half of it. The partner's force wanders in direction,
so each joint is unloaded for a while now and then, and the law then lets K fall by up to
100 Nm/rad per second (a = 0.1 per tick): dips are the law working, but a joint that is soft
more often than stiff during the shaking does not hold its stiffness."""
D2_TOLERANCE = 0.5
"""Nm/rad (10 % of K_min): "back at K_min"."""
D2_BOUND_S = 4.0
"""s after the partner lets go. With eps ~ 0 K falls by 1000 a = 100 Nm/rad per s, so even
from K_max = 200 it needs 2 s; the arm also needs ~1 s to swing back to q0 and the learned
feedforward u to fade. Fig. 3 shows every K at K_min within a few seconds of 16 s."""
D3_RATIO = 2.0
"""Mean K increase of S0-E1 over that of W0-W2. The partner's force acts on the forearm, at
0.3-0.6 m from the shoulder and elbow axes but only ~0.1 m from the wrist axes, so the
proximal joints see several times the torque (and the paper's proximal betas are larger
too); "adapted more largely" in Fig. 3 is a factor well above 2."""

# --- sawing -----------------------------------------------------------------------------

S1_SWING_MIN = 5.0
"""Nm/rad (one K_min): in a cycle where K "rises and falls", its range is at least this."""
S1_CYCLE_FRACTION = 0.9
"""Of the complete cycles after the first (K starts from K_min and needs one to build up)."""
S1_FREQUENCY_TOLERANCE = 0.15
"""Relative: K's dominant frequency within 15 % of the partner's (one FFT bin of a 10-cycle
run is 10 %)."""
S2_MEAN_INCREASE_MAX = 2.0
"""Nm/rad: the other joints' mean K stays within 2 of K_min (40 % of K_min) ..."""
S2_RELATIVE_MAX = 0.2
"""... and below a fifth of the largest mean increase among S1, E1, W1 ("remain at the
default value" while the involved joints adapt)."""
S3_STROKE_MIN_M = 0.03
"""m per cycle. A person's sawing stroke is 0.1-0.3 m; a saw moving less than 3 cm a
cycle has stalled in the cut."""
S3_SUSTAIN_RATIO = 0.7
"""The last third's mean stroke is at least 70 % of the first third's: no dying out."""
S3_RETURN_FRACTION = 0.5
"""In the relax phase the saw travels back at least half of the pull phase's excursion ..."""
S3_RELAX_FORCE_RATIO = 0.3
"""... while the partner's mean force is under 30 % of its pull-phase mean, so the robot, not
the partner, moves it."""

# --- ablation ---------------------------------------------------------------------------

ABLATION_ERROR_RATIO = 0.5
"""Adaptive RMS posture error at most half of fixed K_min's ("far better")."""
ABLATION_STIFFNESS_RATIO = 0.5
"""Adaptive mean K at most half of fixed K_max's ("far less stiffness")."""


@dataclass
class Claim:
    id: str
    statement: str
    criterion: str
    measured: str
    passed: bool
    values: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "statement": self.statement,
            "criterion": self.criterion,
            "measured": self.measured,
            "verdict": "pass" if self.passed else "FAIL",
            "values": self.values,
        }


def _not_measurable(claim_id: str, statement: str, criterion: str, why: str) -> Claim:
    return Claim(claim_id, statement, criterion, f"not measurable: {why}", False)


def _seconds(value: float | None) -> str:
    return "never" if value is None else f"{value:.2f} s"


def _r(x: float, digits: int = 3) -> float:
    return float(round(float(x), digits))


# --- disturbance ------------------------------------------------------------------------


def disturbance_claims(rec: Recording, gains: Gains) -> list[Claim]:
    window = contact_window(rec)
    k_min = np.asarray(gains.k_min)
    if window is None:
        why = "the partner never touched the arm"
        return [
            _not_measurable("D1", D1_STATEMENT, D1_CRITERION, why),
            _not_measurable("D2", D2_STATEMENT, D2_CRITERION, why),
            _not_measurable("D3", D3_STATEMENT, D3_CRITERION, why),
        ]
    return [
        claim_d1(rec, window, k_min),
        claim_d2(rec, window, k_min),
        claim_d3(rec, window, k_min),
    ]


D1_STATEMENT = "Stiffness rises during the disturbance on the proximal joints S0 S1 E0 E1."
D1_CRITERION = (
    f"each of S0 S1 E0 E1: K > K_min + {D1_LEFT_MARGIN} within {D1_RISE_MAX_S} s of the "
    f"shaking's start; over the rest of the shaking mean K >= {D1_MEAN_FACTOR:g} K_min and "
    f"K >= {D1_HELD_FACTOR:g} K_min for >= {D1_HELD_FRACTION:.0%} of the time"
)
D2_STATEMENT = "Stiffness relaxes: every joint's K is back at K_min after the partner lets go."
D2_CRITERION = (
    f"all seven joints: K <= K_min + {D2_TOLERANCE} from {D2_BOUND_S} s after release to the end"
)
D3_STATEMENT = "Proximal joints adapt more than the wrist."
D3_CRITERION = (
    f"mean over the shaking of K - K_min, averaged over S0-E1, >= {D3_RATIO} x that of W0-W2"
)


def claim_d1(rec: Recording, window: Window, k_min: np.ndarray) -> Claim:
    inside = between(rec.t, window.start, window.end)
    t, k = rec.t[inside], rec.stiffness[inside]
    per_joint: dict[str, dict[str, float | None]] = {}
    passed = True
    for j in proximal(rec):
        left = np.flatnonzero(k[:, j] > k_min[j] + D1_LEFT_MARGIN)
        rise = float(t[left[0]] - window.start) if len(left) else None
        held = 0.0
        after = t >= window.start + (rise or 0.0)
        if rise is not None:
            held = float(np.mean(k[after, j] >= D1_HELD_FACTOR * k_min[j]))
        mean_after = float(k[after, j].mean()) if rise is not None else float(k_min[j])
        ok = (
            rise is not None
            and rise <= D1_RISE_MAX_S
            and mean_after >= D1_MEAN_FACTOR * k_min[j]
            and held >= D1_HELD_FRACTION
        )
        passed &= ok
        per_joint[rec.joints[j]] = {
            "rise_s": None if rise is None else _r(rise),
            "held_fraction": _r(held),
            "mean_k": _r(mean_after, 2),
            "peak_k": _r(k[:, j].max(), 2),
        }
    measured = "; ".join(
        f"{name} rise {_seconds(v['rise_s'])}, held {v['held_fraction']:.0%}, "
        f"mean K {v['mean_k']:.1f}"
        for name, v in per_joint.items()
    )
    values = {"window_s": [_r(window.start), _r(window.end)], "joints": per_joint}
    return Claim("D1", D1_STATEMENT, D1_CRITERION, measured, passed, values)


def claim_d2(rec: Recording, window: Window, k_min: np.ndarray) -> Claim:
    check_from = window.end + D2_BOUND_S
    if rec.t[-1] < check_from + 1.0:
        return _not_measurable(
            "D2",
            D2_STATEMENT,
            D2_CRITERION,
            f"the run ends at {rec.t[-1]:.1f} s, before release + {D2_BOUND_S} s + 1 s",
        )
    after = rec.t > window.end
    t, k = rec.t[after], rec.stiffness[after]
    per_joint: dict[str, float] = {}
    passed = True
    for j, name in enumerate(rec.joints):
        above = np.flatnonzero(k[:, j] > k_min[j] + D2_TOLERANCE)
        settle = float(t[above[-1]] - window.end) if len(above) else 0.0
        per_joint[name] = _r(settle, 2)
        passed &= settle <= D2_BOUND_S
    slowest = max(per_joint, key=lambda n: per_joint[n])
    measured = (
        f"last joint back at K_min {per_joint[slowest]:.2f} s after release ({slowest}); "
        + ", ".join(f"{n} {v:.2f}" for n, v in per_joint.items())
    )
    values = {"release_s": _r(window.end), "settle_s": per_joint}
    return Claim("D2", D2_STATEMENT, D2_CRITERION, measured, passed, values)


def claim_d3(rec: Recording, window: Window, k_min: np.ndarray) -> Claim:
    inside = between(rec.t, window.start, window.end)
    increase = (rec.stiffness[inside] - k_min).mean(axis=0)
    near, far = proximal(rec), wrist(rec)
    proximal_k = float(increase[list(near)].mean())
    wrist_k = float(increase[list(far)].mean())
    ratio = proximal_k / wrist_k if wrist_k > 1e-9 else float("inf") if proximal_k > 1e-9 else 0.0
    measured = (
        f"{span(rec, near)} mean increase {proximal_k:.1f} Nm/rad, {span(rec, far)} "
        f"{wrist_k:.1f} Nm/rad, ratio {ratio:.1f}"
    )
    values = {
        "increase_nm_per_rad": {n: _r(v, 2) for n, v in zip(rec.joints, increase, strict=True)},
        "ratio": _r(ratio, 2) if np.isfinite(ratio) else None,
    }
    return Claim("D3", D3_STATEMENT, D3_CRITERION, measured, ratio >= D3_RATIO, values)


# --- sawing -----------------------------------------------------------------------------

S1_STATEMENT = (
    "The stiffness of S1, E1, W1 rises and falls every cycle, at the partner's frequency."
)
S1_CRITERION = (
    f"each of S1 E1 W1: K's range within a cycle >= {S1_SWING_MIN} Nm/rad in >= "
    f"{S1_CYCLE_FRACTION:.0%} of the cycles after the first, and K's dominant frequency within "
    f"{S1_FREQUENCY_TOLERANCE:.0%} of the partner's"
)
S2_STATEMENT = "The other joints (S0, E0, W0, W2) stay near K_min."
S2_CRITERION = (
    f"each of S0 E0 W0 W2: mean K - K_min <= {S2_MEAN_INCREASE_MAX} Nm/rad and <= "
    f"{S2_RELATIVE_MAX} x the largest mean increase of S1 E1 W1"
)
S3_STATEMENT = (
    "The collaboration works: the saw keeps a sustained stroke, and during the partner's relax "
    "phase the robot pulls it back."
)
S3_CRITERION = (
    f"stroke >= {S3_STROKE_MIN_M * 100:.0f} cm in >= 90% of cycles, last third >= "
    f"{S3_SUSTAIN_RATIO} x first third; in >= 90% of cycles the relax phase brings the saw back "
    f">= {S3_RETURN_FRACTION:.0%} of the pull excursion while the partner's force is < "
    f"{S3_RELAX_FORCE_RATIO} x its pull-phase mean"
)


def sawing_claims(rec: Recording, gains: Gains) -> list[Claim]:
    cycles = sawing_cycles(rec)
    k_min = np.asarray(gains.k_min)
    if len(cycles) < 3:
        why = f"only {len(cycles)} complete sawing cycles (need 3)"
        return [
            _not_measurable("S1", S1_STATEMENT, S1_CRITERION, why),
            _not_measurable("S2", S2_STATEMENT, S2_CRITERION, why),
            _not_measurable("S3", S3_STATEMENT, S3_CRITERION, why),
        ]
    return [
        claim_s1(rec, cycles, k_min),
        claim_s2(rec, cycles, k_min),
        claim_s3(rec, cycles),
    ]


def _span(cycles: list[Cycle]) -> Window:
    return Window(cycles[0].start, cycles[-1].end)


def claim_s1(rec: Recording, cycles: list[Cycle], k_min: np.ndarray) -> Claim:
    partner_hz = 1.0 / float(np.mean([c.end - c.start for c in cycles]))
    steady = cycles[1:]
    span = _span(steady)
    inside = between(rec.t, span.start, span.end)
    per_joint: dict[str, dict[str, float]] = {}
    passed = True
    for j in SAWING_JOINTS:
        swings = [float(np.ptp(rec.stiffness[between(rec.t, c.start, c.end), j])) for c in steady]
        fraction = float(np.mean(np.asarray(swings) >= S1_SWING_MIN))
        freq = dominant_frequency(
            rec.t[inside], rec.stiffness[inside, j], 0.25 * partner_hz, 4.0 * partner_hz
        )
        ok = (
            fraction >= S1_CYCLE_FRACTION
            and abs(freq - partner_hz) <= S1_FREQUENCY_TOLERANCE * partner_hz
        )
        passed &= ok
        per_joint[JOINTS[j]] = {
            "cycles_swinging": _r(fraction),
            "median_swing_nm_per_rad": _r(float(np.median(swings)), 2),
            "frequency_hz": _r(freq),
        }
    measured = f"partner {partner_hz:.3f} Hz; " + "; ".join(
        f"{n} swings in {v['cycles_swinging']:.0%} of cycles (median "
        f"{v['median_swing_nm_per_rad']:.1f} Nm/rad) at {v['frequency_hz']:.3f} Hz"
        for n, v in per_joint.items()
    )
    values = {"partner_hz": _r(partner_hz), "cycles": len(cycles), "joints": per_joint}
    return Claim("S1", S1_STATEMENT, S1_CRITERION, measured, passed, values)


def claim_s2(rec: Recording, cycles: list[Cycle], k_min: np.ndarray) -> Claim:
    span = _span(cycles)
    inside = between(rec.t, span.start, span.end)
    increase = (rec.stiffness[inside] - k_min).mean(axis=0)
    involved = float(max(increase[j] for j in SAWING_JOINTS))
    limit = min(S2_MEAN_INCREASE_MAX, S2_RELATIVE_MAX * involved)
    others = {JOINTS[j]: _r(increase[j], 2) for j in SAWING_OTHERS}
    passed = all(v <= limit for v in others.values())
    measured = (
        "mean K - K_min: "
        + ", ".join(f"{n} {v:.2f}" for n, v in others.items())
        + f" Nm/rad (limit {limit:.2f}; most adapting involved joint {involved:.1f})"
    )
    values = {
        "increase_nm_per_rad": others,
        "limit": _r(limit, 2),
        "largest_involved": _r(involved, 2),
    }
    return Claim("S2", S2_STATEMENT, S2_CRITERION, measured, passed, values)


def claim_s3(rec: Recording, cycles: list[Cycle]) -> Claim:
    if np.all(np.isnan(rec.saw_position)):
        return _not_measurable("S3", S3_STATEMENT, S3_CRITERION, "no saw_position in the run")
    t, saw = rec.scenario_t, rec.saw_position
    force = np.linalg.norm(rec.force, axis=1)
    strokes, returns, quiet = [], [], []
    for c in cycles:
        pull, relax = between(t, c.start, c.release), between(t, c.release, c.end)
        whole = pull | relax
        if not pull.any() or not relax.any():
            continue
        strokes.append(float(np.ptp(saw[whole])))
        pulled = float(saw[pull][-1] - saw[pull][0])
        back = float(saw[relax][-1] - saw[relax][0])
        returns.append(-back / pulled if abs(pulled) > 1e-6 else 0.0)
        pull_force = float(force[pull].mean())
        quiet.append(float(force[relax].mean()) / pull_force if pull_force > 1e-9 else 1.0)
    strokes_a = np.asarray(strokes)
    third = max(1, len(strokes) // 3)
    sustain = float(strokes_a[-third:].mean() / strokes_a[:third].mean()) if strokes else 0.0
    stroke_ok = float(np.mean(strokes_a >= S3_STROKE_MIN_M)) if strokes else 0.0
    pulled_back = (
        float(
            np.mean(
                (np.asarray(returns) >= S3_RETURN_FRACTION)
                & (np.asarray(quiet) < S3_RELAX_FORCE_RATIO)
            )
        )
        if strokes
        else 0.0
    )
    passed = stroke_ok >= 0.9 and sustain >= S3_SUSTAIN_RATIO and pulled_back >= 0.9
    measured = (
        f"median stroke {np.median(strokes_a) * 100:.1f} cm, >= {S3_STROKE_MIN_M * 100:.0f} cm in "
        f"{stroke_ok:.0%} of {len(strokes)} cycles, last/first third {sustain:.2f}; relax phase "
        f"returns a median {np.median(returns):.0%} of the pull with partner force at "
        f"{np.median(quiet):.0%} of pull, both met in {pulled_back:.0%} of cycles"
    )
    values = {
        "strokes_m": [_r(s, 4) for s in strokes],
        "return_fraction": [_r(r) for r in returns],
        "relax_force_ratio": [_r(q) for q in quiet],
        "sustain_ratio": _r(sustain),
    }
    return Claim("S3", S3_STATEMENT, S3_CRITERION, measured, passed, values)


# --- ablation ---------------------------------------------------------------------------

ABLATION_STATEMENT = (
    "Adaptation keeps the posture far better than K_min while using far less stiffness than K_max."
)
ABLATION_CRITERION = (
    f"RMS error(adaptive) <= {ABLATION_ERROR_RATIO} x RMS error(fixed K_min) and "
    f"mean K(adaptive) <= {ABLATION_STIFFNESS_RATIO} x mean K(fixed K_max)"
)


def ablation_claim(rows: dict[str, Performance]) -> Claim:
    adaptive, low, high = rows["adaptive"], rows["fixed_k_min"], rows["fixed_k_max"]
    error_ratio = adaptive.rms_error / low.rms_error if low.rms_error > 0 else float("inf")
    stiffness_ratio = (
        adaptive.mean_stiffness / high.mean_stiffness if high.mean_stiffness > 0 else float("inf")
    )
    passed = error_ratio <= ABLATION_ERROR_RATIO and stiffness_ratio <= ABLATION_STIFFNESS_RATIO
    measured = (
        f"RMS error adaptive/K_min = {error_ratio:.2f}, mean K adaptive/K_max = "
        f"{stiffness_ratio:.2f}"
    )
    values = {"error_ratio": _r(error_ratio), "stiffness_ratio": _r(stiffness_ratio)}
    return Claim("A1", ABLATION_STATEMENT, ABLATION_CRITERION, measured, passed, values)
