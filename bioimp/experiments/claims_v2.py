"""Claims v2 (issue #16): the paper's claims as measurements that can fail.

Thresholds, their reasons and each claim's designated negative controls are in
``thresholds_v2.toml`` (committed before any run judged by it); this module only measures.
Each claim carries a ``margin``: >= 0 when it passes, the smallest normalised distance of its
parts to their bounds (a ratio part: measured / bound - 1 or 1 - measured / bound; a fraction
part: fraction - required).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from bioimp.experiments.analysis import (
    JOINTS,
    SAWING_JOINTS,
    SAWING_OTHERS,
    Cycle,
    Window,
    between,
    contact_window,
    error_norm,
    proximal,
    sawing_cycles,
    wrist,
)
from bioimp.experiments.claims import Claim
from bioimp.experiments.recording import Recording
from schemas.messages import Gains

THRESHOLDS_PATH = Path(__file__).with_name("thresholds_v2.toml")
CONTROLS = ("beta0", "a0", "kfixed", "alpha0")
"""The negative controls: the same run with one part of the law removed (thresholds_v2.toml)."""
DISTURBANCE_CLAIMS = ("D1", "D2", "D3", "A1")
SAWING_CLAIMS = ("S1", "S2", "S3", "S4")
CAP = 10.0
"""Margins are capped at +-10 (a bound of 0 or a measured 0 would make them infinite)."""


@cache
def thresholds() -> dict[str, Any]:
    return tomllib.loads(THRESHOLDS_PATH.read_text())


def control_gains(gains: Gains, control: str) -> Gains:
    """``gains`` with one part of the law removed."""
    n = len(gains.beta)
    if control == "beta0":
        return gains.model_copy(update={"beta": [0.0] * n})
    if control == "a0":
        return gains.model_copy(update={"a": 0.0})
    if control == "kfixed":
        return gains.model_copy(update={"k_max": list(gains.k_min)})
    if control == "alpha0":
        return gains.model_copy(update={"alpha": [0.0] * n})
    raise ValueError(f"unknown control {control!r}; choose from {CONTROLS}")


def rise_threshold(gains: Gains) -> np.ndarray:
    """|eps| above which K grows, per joint: the root of beta eps (1 + b eps) = a (inf if
    beta = 0; 0 if a = 0)."""
    out = np.empty(len(gains.beta))
    for j, beta in enumerate(gains.beta):
        a, b = gains.a, gains.b
        if beta <= 0:
            out[j] = math.inf
        elif a <= 0:
            out[j] = 0.0
        elif b <= 0:
            out[j] = a / beta
        else:
            out[j] = (-beta + math.sqrt(beta * beta + 4.0 * beta * a * b)) / (2.0 * beta * b)
    return out


def _cap(x: float) -> float:
    return float(max(-CAP, min(CAP, x))) if math.isfinite(x) else (CAP if x > 0 else -CAP)


def _ratio_at_least(measured: float, bound: float) -> float:
    return _cap(measured / bound - 1.0) if bound > 0 else (CAP if measured >= 0 else -CAP)


def _ratio_at_most(measured: float, bound: float) -> float:
    return _cap(1.0 - measured / bound) if bound > 0 else (CAP if measured <= 0 else -CAP)


def _r(x: float | None, digits: int = 3) -> float | None:
    return None if x is None or not math.isfinite(x) else float(round(float(x), digits))


def _claim(
    claim_id: str, criterion: str, measured: str, margin: float, values: dict[str, Any]
) -> Claim:
    t = thresholds()[claim_id]
    values = {**values, "margin": _r(margin, 4), "controls": list(t["controls"])}
    return Claim(claim_id, t["statement"], criterion, measured, margin >= 0.0, values)


def _unmeasurable(claim_id: str, criterion: str, why: str) -> Claim:
    t = thresholds()[claim_id]
    return Claim(
        claim_id,
        t["statement"],
        criterion,
        f"not measurable: {why}",
        False,
        {"margin": None, "controls": list(t["controls"])},
    )


# --- disturbance ------------------------------------------------------------------------


def shaking_window(rec: Recording) -> Window | None:
    """While the partner shakes (its ``shaking`` phase); the contact window if no phases."""
    shaking = [i for i, p in enumerate(rec.phase) if p == "shaking"]
    if not shaking:
        return contact_window(rec)
    return Window(float(rec.scenario_t[shaking[0]]), float(rec.scenario_t[shaking[-1]]))


def disturbance_claims(
    rec: Recording, gains: Gains, fixed: Mapping[str, Recording] | None = None
) -> list[Claim]:
    window = shaking_window(rec)
    if window is None:
        return [_unmeasurable(c, "", "the partner never shook the arm") for c in DISTURBANCE_CLAIMS]
    d1 = claim_d1(rec, window, gains)
    out = [d1, claim_d2(rec, window, gains, d1), claim_d3(rec, window, gains)]
    out.append(claim_a1(rec, fixed or {}))
    return out


def claim_d1(rec: Recording, window: Window, gains: Gains) -> Claim:
    t_ = thresholds()["D1"]
    k_min = np.asarray(gains.k_min)
    eps_star = rise_threshold(gains)
    inside = between(rec.t, window.start, window.end)
    t, k, eps = rec.t[inside], rec.stiffness[inside], rec.sliding_error[inside]
    joints: dict[str, dict[str, float | None]] = {}
    margins = []
    near = proximal(rec)
    for j in near:
        crossed = np.flatnonzero(np.abs(eps[:, j]) > eps_star[j])
        onset = float(t[crossed[0]]) if len(crossed) else None
        rise = None
        mean_k = float(k_min[j])
        if onset is not None:
            after = t >= onset
            left = np.flatnonzero(after & (k[:, j] > k_min[j] + t_["left_margin_nm_per_rad"]))
            if len(left):
                rise = float(t[left[0]] - onset)
                mean_k = float(k[t >= t[left[0]], j].mean())
        m_rise = _ratio_at_most(rise, t_["rise_max_s"]) if rise is not None else -CAP
        m_mean = _ratio_at_least(mean_k, t_["mean_factor"] * k_min[j])
        margins.append(min(m_rise, m_mean))
        joints[rec.joints[j]] = {
            "eps_threshold": _r(eps_star[j], 4),
            "onset_s": None if onset is None else _r(onset - window.start),
            "rise_after_onset_s": _r(rise),
            "mean_k": _r(mean_k, 2),
            "margin": _r(min(m_rise, m_mean), 4),
        }
    criterion = (
        f"each of {' '.join(rec.joints[j] for j in near)}: K > K_min + {t_['left_margin_nm_per_rad']:g} within "
        f"{t_['rise_max_s']:g} s of |eps| first exceeding the joint's rise threshold eps* "
        f"during the shaking, and mean K from then to the shaking's end >= "
        f"{t_['mean_factor']:g} K_min"
    )
    measured = "; ".join(
        f"{n} onset {_s(v['onset_s'])}, rise +{_s(v['rise_after_onset_s'])}, mean K "
        f"{v['mean_k']:.1f}"
        for n, v in joints.items()
    )
    return _claim("D1", criterion, measured, min(margins), {"joints": joints})


def _s(x: float | None) -> str:
    return "never" if x is None else f"{x:.2f} s"


def claim_d2(rec: Recording, window: Window, gains: Gains, d1: Claim) -> Claim:
    t_ = thresholds()["D2"]
    criterion = (
        f"requires D1; every joint whose K rose during the shaking is within "
        f"{t_['tolerance_nm_per_rad']:g} Nm/rad of K_min from {t_['bound_s']:g} s after "
        "release to the end"
    )
    if rec.t[-1] < window.end + t_["run_after_release_s"]:
        return _unmeasurable(
            "D2",
            criterion,
            f"the run ends at {rec.t[-1]:.1f} s, before release + {t_['run_after_release_s']:g} s",
        )
    k_min = np.asarray(gains.k_min)
    inside = between(rec.t, window.start, window.end)
    rose = [
        j
        for j in range(len(rec.joints))
        if rec.stiffness[inside, j].max() > k_min[j] + thresholds()["D1"]["left_margin_nm_per_rad"]
    ]
    after = rec.t > window.end
    t, k = rec.t[after], rec.stiffness[after]
    settle: dict[str, float | None] = {}
    for j in rose:
        above = np.flatnonzero(k[:, j] > k_min[j] + t_["tolerance_nm_per_rad"])
        settle[rec.joints[j]] = float(t[above[-1]] - window.end) if len(above) else 0.0
    if not d1.passed:
        margin = -CAP
        measured = "D1 does not hold (nothing to relax from); for information: " + (
            ", ".join(
                f"{n} back {v:.2f} s after release" for n, v in settle.items() if v is not None
            )
            or "no joint rose"
        )
    elif not rose:
        margin, measured = -CAP, "no joint's K rose"
    else:
        slowest = max(settle, key=lambda n: settle[n] or 0.0)
        margin = _ratio_at_most(settle[slowest] or 0.0, t_["bound_s"])
        measured = f"slowest {slowest} back {settle[slowest]:.2f} s after release; " + ", ".join(
            f"{n} {v:.2f}" for n, v in settle.items() if v is not None
        )
    values = {"release_s": _r(window.end), "settle_s": {n: _r(v, 3) for n, v in settle.items()}}
    return _claim("D2", criterion, measured, margin, values)


def claim_d3(rec: Recording, window: Window, gains: Gains) -> Claim:
    t_ = thresholds()["D3"]
    inside = between(rec.t, window.start, window.end)
    rise = (rec.stiffness[inside] - np.asarray(gains.k_min)).mean(axis=0)
    near, far = proximal(rec), wrist(rec)
    smallest = float(min(rise[j] for j in near))
    largest = float(max(rise[j] for j in far))
    m_rel = _ratio_at_least(smallest, t_["factor"] * largest) if largest > 1e-9 else CAP
    margin = min(m_rel, _ratio_at_least(smallest, t_["min_rise_nm_per_rad"]))
    sj = rec.joints[min(near, key=lambda j: rise[j])]
    lj = rec.joints[max(far, key=lambda j: rise[j])]
    criterion = (
        f"smallest proximal mean rise of K over the shaking >= {t_['factor']:g} x the largest "
        f"wrist one, and >= {t_['min_rise_nm_per_rad']:g} Nm/rad"
    )
    measured = f"smallest proximal {sj} {smallest:.2f}, largest wrist {lj} {largest:.2f} Nm/rad"
    values = {"rise_nm_per_rad": {n: _r(v, 3) for n, v in zip(rec.joints, rise, strict=True)}}
    return _claim("D3", criterion, measured, margin, values)


def claim_a1(rec: Recording, fixed: Mapping[str, Recording]) -> Claim:
    t_ = thresholds()["A1"]
    criterion = (
        f"RMS posture error <= {t_['error_ratio_max']:g} x fixed K_min's and mean K <= "
        f"{t_['stiffness_ratio_max']:g} x fixed K_max's (same seed)"
    )
    if "fixed_k_min" not in fixed or "fixed_k_max" not in fixed:
        return _unmeasurable("A1", criterion, "needs the fixed-K runs (--ablation)")

    def rms(r: Recording) -> float:
        return float(np.sqrt(np.mean(error_norm(r) ** 2)))

    error_ratio = rms(rec) / rms(fixed["fixed_k_min"])
    stiffness_ratio = float(rec.stiffness.mean() / fixed["fixed_k_max"].stiffness.mean())
    margin = min(
        _ratio_at_most(error_ratio, t_["error_ratio_max"]),
        _ratio_at_most(stiffness_ratio, t_["stiffness_ratio_max"]),
    )
    measured = (
        f"RMS error / fixed K_min's {error_ratio:.3f}, mean K / fixed K_max's {stiffness_ratio:.3f}"
    )
    values = {"error_ratio": _r(error_ratio, 4), "stiffness_ratio": _r(stiffness_ratio, 4)}
    return _claim("A1", criterion, measured, margin, values)


# --- sawing -----------------------------------------------------------------------------


def sawing_claims(
    rec: Recording, gains: Gains, fixed: Mapping[str, Recording] | None = None
) -> list[Claim]:
    cycles = sawing_cycles(rec)
    if len(cycles) < 3:
        why = f"only {len(cycles)} complete sawing cycles (need 3)"
        return [_unmeasurable(c, "", why) for c in SAWING_CLAIMS]
    fixed = fixed or {}
    return [
        claim_s1(rec, cycles, gains),
        claim_s2(rec, cycles, gains),
        claim_s3(rec, cycles, fixed),
        claim_s4(rec, cycles, fixed),
    ]


def claim_s1(rec: Recording, cycles: list[Cycle], gains: Gains) -> Claim:
    t_ = thresholds()["S1"]
    k_min = np.asarray(gains.k_min)
    steady = cycles[1:]
    joints: dict[str, dict[str, float | None]] = {}
    margins = []
    for j in SAWING_JOINTS:
        swing_ok, peak_ok, end_ok, lags = [], [], [], []
        for c in steady:
            inside = between(rec.t, c.start, c.end)
            k, t = rec.stiffness[inside, j], rec.t[inside]
            relax = c.end - c.release
            swing_ok.append(float(np.ptp(k)) >= t_["swing_min_nm_per_rad"])
            peak_t = float(t[int(np.argmax(k))])
            lags.append((peak_t - c.release) / relax if relax > 0 else math.inf)
            peak_ok.append(peak_t <= c.release + t_["peak_lag_max_fraction"] * relax)
            end = between(t, c.end - t_["end_window_fraction"] * relax, c.end)
            end_ok.append(
                bool(end.any()) and float(k[end].max()) <= k_min[j] + t_["end_tolerance_nm_per_rad"]
            )
        ok = np.asarray(swing_ok) & np.asarray(peak_ok) & np.asarray(end_ok)
        fraction = float(ok.mean())
        margins.append(fraction - t_["cycle_fraction"])
        joints[JOINTS[j]] = {
            "cycles_ok": _r(fraction),
            "swing_ok": _r(float(np.mean(swing_ok))),
            "peak_in_pull_ok": _r(float(np.mean(peak_ok))),
            "back_at_k_min_ok": _r(float(np.mean(end_ok))),
            "median_peak_lag_of_relax": _r(float(np.median(lags))),
        }
    criterion = (
        f"each of S1 E1 W1, in >= {t_['cycle_fraction']:.0%} of the cycles after the first: K's "
        f"range >= {t_['swing_min_nm_per_rad']:g} Nm/rad, its peak before release + "
        f"{t_['peak_lag_max_fraction']:g} x the relax half, and K <= K_min + "
        f"{t_['end_tolerance_nm_per_rad']:g} in the relax half's last "
        f"{t_['end_window_fraction']:.0%}"
    )
    measured = f"{len(steady)} cycles; " + "; ".join(
        f"{n} ok in {v['cycles_ok']:.0%} (swing {v['swing_ok']:.0%}, peak {v['peak_in_pull_ok']:.0%}, "
        f"back {v['back_at_k_min_ok']:.0%})"
        for n, v in joints.items()
    )
    return _claim(
        "S1", criterion, measured, min(margins), {"cycles": len(steady), "joints": joints}
    )


def claim_s2(rec: Recording, cycles: list[Cycle], gains: Gains) -> Claim:
    t_ = thresholds()["S2"]
    span = between(rec.t, cycles[0].start, cycles[-1].end)
    rise = (rec.stiffness[span] - np.asarray(gains.k_min)).mean(axis=0)
    involved = float(max(rise[j] for j in SAWING_JOINTS))
    limit = min(t_["mean_rise_max_nm_per_rad"], t_["relative_max"] * involved)
    worst = float(max(rise[j] for j in SAWING_OTHERS))
    margin = min(
        _ratio_at_most(worst, limit) if limit > 0 else -CAP,
        _ratio_at_least(involved, t_["involved_min_nm_per_rad"]),
    )
    eps_star = rise_threshold(gains)
    eps_ratio = max(
        float(np.abs(rec.sliding_error[span, j]).max() / eps_star[j]) if eps_star[j] > 0 else CAP
        for j in SAWING_OTHERS
    )
    criterion = (
        f"each of S0 E0 W0 W2: mean rise of K <= {t_['mean_rise_max_nm_per_rad']:g} Nm/rad and <= "
        f"{t_['relative_max']:g} x the largest of S1 E1 W1, which is >= "
        f"{t_['involved_min_nm_per_rad']:g}"
    )
    measured = (
        f"others' largest mean rise {worst:.2f} (limit {limit:.2f}), involved {involved:.1f} "
        f"Nm/rad; others' max |eps| / eps* = {eps_ratio:.2f}"
        + (" (the others' part cannot fail here)" if eps_ratio < 1.0 else "")
    )
    values = {
        "rise_nm_per_rad": {JOINTS[j]: _r(rise[j], 3) for j in range(len(JOINTS))},
        "others_eps_over_threshold": _r(eps_ratio, 4),
    }
    return _claim("S2", criterion, measured, margin, values)


def _cycle_table(rec: Recording, cycles: list[Cycle]) -> dict[str, np.ndarray]:
    """Per cycle: stroke (m), return in the relax half (m), half-return time (s), partner's
    mean force in relax / in pull."""
    t, saw = rec.scenario_t, rec.saw_position
    force = np.linalg.norm(rec.force, axis=1)
    rows: dict[str, list[float]] = {
        "stroke": [],
        "back": [],
        "half_s": [],
        "quiet": [],
        "fraction": [],
    }
    for c in cycles:
        pull, relax = between(t, c.start, c.release), between(t, c.release, c.end)
        if not pull.any() or not relax.any():
            continue
        rows["stroke"].append(float(np.ptp(saw[pull | relax])))
        at_release = float(saw[relax][0])
        rows["back"].append(at_release - float(saw[relax][-1]))
        excursion = at_release - float(saw[pull][0])
        rows["fraction"].append(rows["back"][-1] / excursion if abs(excursion) > 1e-6 else 0.0)
        target = at_release - 0.5 * excursion
        reached = np.flatnonzero(saw[relax] <= target)
        rows["half_s"].append(
            float(t[relax][reached[0]] - c.release) if len(reached) else c.end - c.release
        )
        pull_force = float(force[pull].mean())
        rows["quiet"].append(float(force[relax].mean()) / pull_force if pull_force > 1e-9 else 1.0)
    return {k: np.asarray(v) for k, v in rows.items()}


def claim_s3(rec: Recording, cycles: list[Cycle], fixed: Mapping[str, Recording]) -> Claim:
    t_ = thresholds()["S3"]
    criterion = (
        f"median return of the saw in the relax half >= {t_['return_gain_min']:g} x the "
        f"fixed-K_min run's (same seed), with the partner's relax-half force < "
        f"{t_['relax_force_ratio']:g} x its pull-half mean in >= {t_['cycle_fraction']:.0%} of cycles"
    )
    if np.all(np.isnan(rec.saw_position)):
        return _unmeasurable("S3", criterion, "no saw_position in the run")
    if "fixed_k_min" not in fixed:
        return _unmeasurable("S3", criterion, "needs the fixed-K_min run (--ablation)")
    mine = _cycle_table(rec, cycles)
    base = _cycle_table(fixed["fixed_k_min"], sawing_cycles(fixed["fixed_k_min"]))
    if not len(base["back"]):
        return _unmeasurable("S3", criterion, "the fixed-K_min run has no complete cycle")
    back, base_back = float(np.median(mine["back"])), float(np.median(base["back"]))
    quiet = float(np.mean(mine["quiet"] < t_["relax_force_ratio"]))
    gain = back / base_back if base_back > 1e-6 else (CAP if back > 0 else 0.0)
    margin = min(_ratio_at_least(gain, t_["return_gain_min"]), quiet - t_["cycle_fraction"])
    measured = (
        f"median return {back * 100:.1f} cm vs fixed K_min {base_back * 100:.1f} cm "
        f"({gain:.2f}x); partner quiet in the relax half in {quiet:.0%} of cycles (median "
        f"{np.median(mine['quiet']):.0%} of its pull force)"
    )
    values = {
        "return_m": _r(back, 4),
        "fixed_k_min_return_m": _r(base_back, 4),
        "gain": _r(gain, 4),
        "quiet_fraction": _r(quiet),
        "return_per_cycle_m": [_r(x, 4) for x in mine["back"]],
        # Information only, not judged: the return as a share of the cycle's own excursion
        # (an arm that went out less has less to bring back).
        "return_fraction_info": _r(float(np.median(mine["fraction"])), 3),
        "fixed_k_min_return_fraction_info": _r(float(np.median(base["fraction"])), 3),
    }
    return _claim("S3", criterion, measured, margin, values)


def claim_s4(rec: Recording, cycles: list[Cycle], fixed: Mapping[str, Recording]) -> Claim:
    t_ = thresholds()["S4"]
    criterion = (
        f"median stroke >= {t_['stroke_vs_kmin_min']:g} x fixed K_min's and >= "
        f"{t_['stroke_vs_kmax_min']:g} x fixed K_max's; median time from release to half-way "
        f"back <= {t_['half_return_time_vs_kmin_max']:g} x fixed K_min's (same seed)"
    )
    if np.all(np.isnan(rec.saw_position)):
        return _unmeasurable("S4", criterion, "no saw_position in the run")
    if "fixed_k_min" not in fixed or "fixed_k_max" not in fixed:
        return _unmeasurable("S4", criterion, "needs the fixed-K runs (--ablation)")
    mine = _cycle_table(rec, cycles)
    low = _cycle_table(fixed["fixed_k_min"], sawing_cycles(fixed["fixed_k_min"]))
    high = _cycle_table(fixed["fixed_k_max"], sawing_cycles(fixed["fixed_k_max"]))
    if not len(low["stroke"]) or not len(high["stroke"]):
        return _unmeasurable("S4", criterion, "a fixed-K run has no complete cycle")
    stroke = float(np.median(mine["stroke"]))
    s_low, s_high = float(np.median(low["stroke"])), float(np.median(high["stroke"]))
    half, half_low = float(np.median(mine["half_s"])), float(np.median(low["half_s"]))
    margin = min(
        _ratio_at_least(stroke, t_["stroke_vs_kmin_min"] * s_low),
        _ratio_at_least(stroke, t_["stroke_vs_kmax_min"] * s_high),
        _ratio_at_most(half, t_["half_return_time_vs_kmin_max"] * half_low),
    )
    measured = (
        f"median stroke {stroke * 100:.1f} cm (fixed K_min {s_low * 100:.1f}, fixed K_max "
        f"{s_high * 100:.1f}); half-way back after {half:.2f} s (fixed K_min {half_low:.2f} s)"
    )
    values = {
        "stroke_m": _r(stroke, 4),
        "fixed_k_min_stroke_m": _r(s_low, 4),
        "fixed_k_max_stroke_m": _r(s_high, 4),
        "half_return_s": _r(half, 4),
        "fixed_k_min_half_return_s": _r(half_low, 4),
    }
    return _claim("S4", criterion, measured, margin, values)


def evaluate_v2(
    experiment: str, rec: Recording, gains: Gains, fixed: Mapping[str, Recording] | None = None
) -> list[Claim]:
    if experiment == "disturbance":
        return disturbance_claims(rec, gains, fixed)
    return sawing_claims(rec, gains, fixed)
