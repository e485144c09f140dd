"""Turn recorded runs into the experiment's figures, summary.json and report.md."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bioimp.experiments import claims as claims_module
from bioimp.experiments.analysis import (
    contact_window,
    median_stroke,
    performance,
    sawing_cycles,
)
from bioimp.experiments.claims import Claim, ablation_claim, disturbance_claims, sawing_claims
from bioimp.experiments.claims_v2 import evaluate_v2, thresholds
from bioimp.experiments.figures import ablation_figure, disturbance_figure, sawing_figure
from bioimp.experiments.recording import Recording
from schemas.keys import DEFAULT_ROBOT
from schemas.messages import Gains
from schemas.presets import PresetName

VARIANT_TITLES = {
    "adaptive": "adaptive (Algorithm 1)",
    "fixed_k_min": "fixed K = K_min (control kfixed)",
    "fixed_k_max": "fixed K = K_max",
    "beta0": "control beta = 0",
    "a0": "control a = 0",
    "alpha0": "control alpha = 0",
}
FIXED = ("fixed_k_min", "fixed_k_max")
CONTROL_RUN = {"kfixed": "fixed_k_min", "beta0": "beta0", "a0": "a0", "alpha0": "alpha0"}
"""The run each control is judged on (K_max = K_min is the fixed-K_min run)."""


@dataclass
class RunResult:
    """One run of the stack: what was asked, what it took, where the recording is."""

    variant: str
    mcap: Path
    gains: Gains
    wall_s: float
    """The sim process's lifetime (start-up, lockstep run, exit), s."""
    recorder: dict[str, Any] = field(default_factory=dict)
    """The recorder's loss accounting from the file's metadata."""
    exit_codes: dict[str, int] = field(default_factory=dict)
    cpu_s: dict[str, float] = field(default_factory=dict)
    """CPU seconds per process (router, recorder, controller, sim)."""
    load_average: float | None = None
    """The machine's 1-minute load average when the run started (the RTF depends on it)."""
    cpus: dict[str, list[int]] = field(default_factory=dict)
    """The CPUs each pinned process ran on (the RTF depends on it too)."""


def evaluate(experiment: PresetName, rec: Recording, gains: Gains) -> list[Claim]:
    if experiment == "disturbance":
        return disturbance_claims(rec, gains)
    return sawing_claims(rec, gains)


def _figure(experiment: PresetName, rec: Recording, gains: Gains, path: Path, title: str) -> Path:
    if experiment == "disturbance":
        return disturbance_figure(rec, contact_window(rec), gains.k_min, path, title)
    return sawing_figure(rec, sawing_cycles(rec), gains.k_min, path, title)


COVERAGE_SLACK_PERIODS = 1.5
"""How far the first and last recorded states may sit from 0 and the run's duration: the sim
publishes one state at t = 0 and one per step up to ``duration_s``; more than this missing at
either end is a lost head or tail (a torn last chunk), which seq gaps inside the file miss."""


def _seconds(cover: list[float | None] | None) -> str:
    """The recorded states' first and last simulated time, as the report prints them."""
    if not cover or cover[0] is None or cover[1] is None:
        return "? to ? s"
    return f"{cover[0]:.3f} to {cover[1]:.3f} s"


def _integrity(rec: Recording, run: RunResult, config: dict[str, Any]) -> dict[str, Any]:
    slack_s = COVERAGE_SLACK_PERIODS / float(config.get("rate_hz") or 1000.0)
    duration_s = config.get("duration_s")
    first_s = float(rec.t[0]) if len(rec.t) else None
    last_s = float(rec.t[-1]) if len(rec.t) else None
    complete = (
        first_s is not None
        and last_s is not None
        and first_s <= slack_s
        and (duration_s is None or last_s >= float(duration_s) - slack_s)
    )
    return {
        "messages": rec.counts,
        "seq_gaps_in_file": rec.seq_gaps,
        "states_cover_s": [first_s, last_s],
        "complete": complete,
        "recorder": run.recorder,
        "lossless": complete
        and not any(rec.seq_gaps.values())
        and run.recorder.get("queue_overflows", "0") == "0"
        and run.recorder.get("seq_gaps", "0") == "0",
    }


def build(
    out_dir: Path,
    experiment: PresetName,
    config: dict[str, Any],
    runs: dict[str, RunResult],
    recordings: dict[str, Recording] | None = None,
) -> dict[str, Any]:
    """Analyse ``runs`` (``adaptive`` required; the fixed-K variants make an ablation)."""
    recordings = recordings or {}
    for name, run in runs.items():
        if name not in recordings:
            recordings[name] = _load(run.mcap, config.get("robot", DEFAULT_ROBOT))
    main = runs["adaptive"]
    rec = recordings["adaptive"]
    figure_name = "fig3_disturbance.png" if experiment == "disturbance" else "fig5_sawing.png"
    label = config.get("label") or f"{experiment}, preset {config.get('preset')}"
    figures = [
        _figure(
            experiment,
            rec,
            main.gains,
            out_dir / figure_name,
            f"{label}, seed {config.get('seed')}",
        ).name
    ]
    claims_v1 = evaluate(experiment, rec, main.gains)
    fixed = {name: recordings[name] for name in FIXED if name in recordings}
    claims = evaluate_v2(experiment, rec, main.gains, fixed)
    controls: dict[str, dict[str, Any]] = {}
    for control, run_name in CONTROL_RUN.items():
        if run_name in recordings and (run_name != "fixed_k_min" or config.get("controls")):
            judged = evaluate_v2(experiment, recordings[run_name], main.gains, fixed)
            controls[control] = {
                c.id: {"verdict": "pass" if c.passed else "FAIL", "margin": c.values.get("margin")}
                for c in judged
            }
    control_check = {
        c.id: {
            "designated": c.values["controls"],
            "run": [k for k in c.values["controls"] if k in controls],
            "passed_under": [
                k
                for k in c.values["controls"]
                if controls.get(k, {}).get(c.id, {}).get("verdict") == "pass"
            ],
        }
        for c in claims
    }

    ablation: dict[str, Any] | None = None
    if all(name in runs for name in FIXED):
        rows = {name: performance(recordings[name]) for name in runs}
        claim = ablation_claim(rows)
        claims_v1.append(claim)
        for name in runs:
            if name in FIXED:
                fig = f"fig_{experiment}_{name}.png"
                _figure(
                    experiment,
                    recordings[name],
                    runs[name].gains,
                    out_dir / fig,
                    f"{experiment}: {VARIANT_TITLES.get(name, name)}",
                )
                figures.append(fig)
        figures.append(
            ablation_figure(
                recordings,
                out_dir / "fig_ablation.png",
                f"{experiment}: ablation",
                contact_window(rec) if experiment == "disturbance" else None,
                sawing_cycles(rec) if experiment == "sawing" else (),
            ).name
        )
        table: dict[str, dict[str, float]] = {name: rows[name].as_dict() for name in runs}
        if experiment == "sawing":  # what stiffness costs the task: the saw's travel
            for name in runs:
                table[name]["median_saw_stroke_m"] = median_stroke(recordings[name])
        ablation = {
            "table": table,
            "claim": claim.as_dict(),
        }

    summary: dict[str, Any] = {
        "experiment": experiment,
        "config": config,
        "passed": all(c.passed for c in claims),
        "claims": [c.as_dict() for c in claims],
        "claims_v1": [c.as_dict() for c in claims_v1],
        "controls": controls,
        "control_check": control_check,
        "runs": {
            name: {
                "mcap": run.mcap.name,
                "wall_s": round(run.wall_s, 2),
                "sim_s": round(recordings[name].duration, 3),
                "real_time_factor": round(recordings[name].real_time_factor, 2),
                "k_min": run.gains.k_min,
                "k_max": run.gains.k_max,
                "beta": run.gains.beta,
                "exit_codes": run.exit_codes,
                "cpu_s": run.cpu_s,
                "load_average": run.load_average,
                "cpus": run.cpus,
                "integrity": _integrity(recordings[name], run, config),
                "gains": run.gains.model_dump(mode="json"),
                "recorder": run.recorder,
            }
            for name, run in runs.items()
        },
        "ablation": ablation,
        "figures": figures,
        "thresholds_v2": thresholds(),
        "thresholds": {
            name: getattr(claims_module, name)
            for name in dir(claims_module)
            if name[:2] in ("D1", "D2", "D3", "S1", "S2", "S3", "AB")
            and name.isupper()
            and isinstance(getattr(claims_module, name), int | float)
        },
    }
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out_dir / "report.md").write_text(_markdown(summary, claims))
    return summary


def _load(path: Path, robot: str) -> Recording:
    from bioimp.experiments.recording import load

    return load(path, robot)


def _effects_text(effects: str) -> str:
    if effects in ("", "none"):
        return "ideal (`--ideal`: the ideal arm, the partner an ideal force source)"
    return f"non-ideal, effects `{effects}` (docs/robot_sim.md)"


def _margin(margin: float | None) -> str:
    return "-" if margin is None else f"{margin:+.3f}"


def _control_text(check: dict[str, Any] | None) -> str:
    if not check:
        return "-"
    if not check["run"]:
        return ", ".join(check["designated"]) + " (not run)"
    if check["passed_under"]:
        return "**cannot fail**: passes " + ", ".join(check["passed_under"])
    return ", ".join(check["run"]) + ": all fail it"


def _placement(cpus: dict[str, list[int]]) -> str:
    if not cpus:
        return "no process pinned to a CPU"
    by_cpus: dict[str, list[str]] = {}
    for name, on in cpus.items():
        by_cpus.setdefault(",".join(map(str, on)), []).append(name)
    return "; ".join(f"{', '.join(names)} on CPU {on}" for on, names in by_cpus.items())


def _markdown(summary: dict[str, Any], claims: list[Claim]) -> str:
    experiment = summary["experiment"]
    config = summary["config"]
    paper = "Fig. 3 (anti-disturbance test)" if experiment == "disturbance" else "Fig. 5 (sawing)"
    main = summary["runs"]["adaptive"]
    verdict = "all claims hold" if summary["passed"] else "SOME CLAIMS FAIL"
    arm = config.get("arm") or {"title": "the simulated Baxter left arm", "paper": True}
    does = "Reproduces" if arm["paper"] else "Runs the scenario of"
    lines = [
        f"# bioimp experiment: {experiment}",
        "",
        f"{does} the paper's {paper} on {arm['title']}, with the real "
        "distributed stack (router, sim in lockstep, controller, recorder as separate processes).",
        "",
        (
            "The claims are the paper's: they are about Baxter, the arm this run is on."
            if arm["paper"]
            else f"**Not the paper's arm.** The paper's claims are about Baxter; here they are "
            f"judged on {config.get('model')} with the same thresholds, for comparison: these "
            "verdicts are not the paper's."
        ),
        "",
        f"- **Verdict: {verdict}** ({sum(c.passed for c in claims)}/{len(claims)} pass)"
        + ("" if arm["paper"] else f" on {config.get('model')}, not the paper's arm"),
        f"- seed {config.get('seed')}, {main['sim_s']:.1f} s simulated at "
        f"{main['real_time_factor']:.2f}x real time (lockstep; the sim process ran "
        f"{main['wall_s']:.1f} s including start-up; 1-minute load average "
        f"{main['load_average'] if main['load_average'] is not None else '?'} at its start; "
        "CPU seconds: "
        + (", ".join(f"{k} {v:.1f}" for k, v in main["cpu_s"].items()) or "?")
        + "; "
        + _placement(main.get("cpus", {}))
        + ")",
        "- gains: "
        + (f"preset `{config['preset']}`" if config.get("preset") else "no stored preset")
        + (f", {config['label']}" if config.get("label") else "")
        + f"; K in [{min(main['k_min']):g}, {max(main['k_max']):g}] Nm/rad",
        f"- recording: `{main['mcap']}`, lossless: {main['integrity']['lossless']} "
        f"(messages {main['integrity']['messages']}; states from "
        f"{_seconds(main['integrity'].get('states_cover_s'))})",
        f"- arm and partner: {_effects_text(config.get('effects', 'none'))}",
        "",
        "## Claims (v2, `bioimp/experiments/thresholds_v2.toml`)"
        + ("" if arm["paper"] else f", judged on {config.get('model')}: not the paper's arm"),
        "",
        "| claim | statement | criterion | measured | margin | verdict | controls that must fail it |",
        "|---|---|---|---|---|---|---|",
    ]
    check = summary.get("control_check", {})
    for c in claims:
        margin = c.values.get("margin")
        lines.append(
            f"| {c.id} | {c.statement} | {c.criterion} | {c.measured} | "
            f"{'-' if margin is None else f'{margin:+.3f}'} | "
            f"{'pass' if c.passed else '**FAIL**'} | {_control_text(check.get(c.id))} |"
        )
    if summary.get("controls"):
        ids = [c.id for c in claims]
        lines += [
            "",
            "## Negative controls",
            "",
            "Each control is the same seed and environment with one part of the law removed; "
            "a designated control (bold) must fail its claim, or the claim is reported "
            '"cannot fail". Cells: verdict (margin).',
            "",
            "| control | " + " | ".join(ids) + " |",
            "|---|" + "---|" * len(ids),
        ]
        for control, judged in summary["controls"].items():
            cells = []
            for cid in ids:
                v = judged.get(cid, {})
                text = f"{v.get('verdict', '?')} ({_margin(v.get('margin'))})"
                designated = control in check.get(cid, {}).get("designated", [])
                cells.append(f"**{text}**" if designated else text)
            lines.append(f"| {control} | " + " | ".join(cells) + " |")
    v1 = summary.get("claims_v1") or []
    if v1:
        lines += [
            "",
            "Claims v1 (the earlier definitions, `bioimp/experiments/claims.py`): "
            + ", ".join(f"{c['id']} {c['verdict']}" for c in v1),
        ]
    lines += ["", "## Figures", ""]
    for fig in summary["figures"]:
        lines += [f"![{fig}]({fig})", ""]
    if summary["ablation"]:
        lines += [
            "## Ablation",
            "",
            "Same scenario and seed; fixed K is the same law with k_min = k_max (the "
            "feedforward u still learns), set through the gains queryable.",
            "",
            "| variant | RMS error (rad) | peak error (rad) | mean K (Nm/rad) | mean abs tau (Nm) |"
            + (" median saw stroke (cm) |" if experiment == "sawing" else ""),
            "|---|---|---|---|---|" + ("---|" if experiment == "sawing" else ""),
        ]
        for name, row in summary["ablation"]["table"].items():
            stroke = row.get("median_saw_stroke_m")
            lines.append(
                f"| {VARIANT_TITLES.get(name, name)} | {row['rms_error_rad']:.4f} | "
                f"{row['peak_error_rad']:.4f} | {row['mean_stiffness_nm_per_rad']:.1f} | "
                f"{row['mean_abs_torque_nm']:.2f} |"
                + ("" if stroke is None else f" {stroke * 100:.1f} |")
            )
        lines.append("")
    lines += [
        "Thresholds and the reasons for them: `bioimp/experiments/claims.py`; "
        "method: `docs/experiments.md`.",
        "",
    ]
    return "\n".join(lines)
