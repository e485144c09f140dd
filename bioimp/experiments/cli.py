"""Reproduce the paper's experiments on the simulated arm, with figures and a report.

  bioimp experiment disturbance [--seed N | --seeds N] [--duration-s S] [--out DIR] [--controls]
  bioimp experiment sawing      [--ideal | --effects LIST] [--no-ablation] [--gains FILE.json] ...
  bioimp experiment disturbance --model baxter-right|panda|ur5|PATH.urdf ...

Launches the real distributed stack as separate processes on a private Zenoh router: the
recorder, the controller (the experiment's preset), and the sim in lockstep with the
scenario's simulated partner; with two or more CPUs the sim and the controller share one
(faster than real time: ~1.4x sawing, ~1.7x disturbance on 2 cores), the router and the
recorder take the others. When the sim's duration is over everything is stopped, the
MCAP is analysed and DIR (default runs/<experiment>-<timestamp>/) receives run.mcap, the
figures (PNG), summary.json and report.md with every claim, its measured value and verdict.
Exit code 0 when every claim holds, 1 when one fails, 3 when the stack itself failed.
The paper's claims are about Baxter (bioimp.experiments.arms); another arm's report says so.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from pydantic import Field

from bioimp.runtime.cli import add_old_spelling, keep_env_to_self, settings_from_args
from bioimp.runtime.settings import CommandSettings
from schemas.presets import EXPERIMENT_NAMES, PRESET_NAMES, ExperimentName, PresetName

if TYPE_CHECKING:
    from bioimp.experiments.arms import ExperimentArm

EXPERIMENTS = EXPERIMENT_NAMES  # each experiment is named after the preset it runs


class ExperimentSettings(CommandSettings):
    renamed: ClassVar[Mapping[str, str]] = {"duration": "duration_s", "rate": "rate_hz"}

    seed: int = Field(default=1, ge=0, le=2**32 - 1, description="Seed of the partner.")
    duration_s: float | None = Field(
        default=None, gt=0.0, description="Simulated seconds (default: the experiment's)."
    )
    out: Path | None = Field(default=None, description="Output directory.")
    preset: PresetName | None = Field(
        default=None, description="Gain preset to start with (default: the experiment's)."
    )
    gains: Path | None = Field(default=None, description="A Gains JSON file to set first.")
    analyse: Path | None = Field(default=None, description="Re-analyse this earlier run.")
    ablation: bool = Field(default=True, description="Also run fixed K_min and fixed K_max.")
    controls: bool = Field(default=False, description="Also run the negative controls.")
    seeds: int | None = Field(default=None, ge=1, le=100, description="Run this many seeds.")
    ideal: bool = Field(default=False, description="The ideal arm and partner (as before v2).")
    effects: str | None = Field(default=None, max_length=200, description="Sim effects.")
    tank: bool = Field(default=False, description="Run the law with the energy tank.")
    rate_hz: float = Field(
        default=1000.0, ge=50.0, le=5000.0, description="Control rate of sim and controller, Hz."
    )
    model: str = Field(
        default="baxter-left",
        min_length=1,
        max_length=500,
        description="The arm: baxter-left, baxter-right, panda, ur5 or a PATH.urdf.",
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("experiment", choices=EXPERIMENTS, help="which of the paper's tasks")
    parser.add_argument("--seed", type=int, help="seed of the simulated partner (default 1)")
    parser.add_argument(
        "--duration-s",
        type=float,
        metavar="S",
        help="simulated seconds (default 25 for disturbance: shaking 2-16 s then relaxation; "
        "30 for sawing: 14 cycles)",
    )
    add_old_spelling(parser, "--duration", "--duration-s", "S")
    parser.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="output directory (default runs/<experiment>-<timestamp>/)",
    )
    parser.add_argument(
        "--model",
        metavar="NAME|PATH.urdf",
        help="the arm: baxter-left (default: the paper's arm, the project's figures), "
        "baxter-right (the mirrored arm, shaken with the mirrored force), panda, ur5 or a "
        "PATH.urdf. The paper's claims are about Baxter (left and right); on another arm the "
        "report shows the same figures and verdicts, labelled as not the paper's arm. Arms "
        "other than baxter-left run the ideal arm (--ideal); sawing runs on baxter-left only "
        "(it needs the saw's tool frame, which only that model carries)",
    )
    parser.add_argument(
        "--preset",
        choices=PRESET_NAMES,
        help="gain preset the controller starts with (default: the experiment's own): "
        "disturbance or sawing on baxter-left and baxter-right, panda on panda; other arms "
        'have none, their gains follow the rule of docs/controller.md "Presets for other '
        'arms"',
    )
    parser.add_argument(
        "--gains",
        type=Path,
        metavar="FILE.json",
        help="a Gains JSON file, set through the controller's gains queryable before the run "
        "(e.g. beta = 0 to see the claims fail without adaptation)",
    )
    parser.add_argument(
        "--analyse",
        type=Path,
        metavar="DIR",
        help="run nothing: analyse the recordings of an earlier run in DIR again and rewrite "
        "its figures, summary.json and report.md",
    )
    parser.add_argument(
        "--rate-hz",
        type=float,
        metavar="HZ",
        help="control rate of the sim and the controller, 50-5000 Hz (default 1000, the "
        "paper's); the law keeps its continuous-time behaviour at any rate",
    )
    add_old_spelling(parser, "--rate", "--rate-hz", "HZ")
    parser.add_argument(
        "--tank",
        action="store_true",
        default=None,
        help="run the law with the energy tank (passivity monitor) at its default size: "
        '50 J, floor 0.5 J (docs/controller.md "Energy tank")',
    )
    parser.add_argument(
        "--ablation",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="also run fixed K = K_min and fixed K = K_max on the same scenario and seed (on by "
        "default: claims A1, S3 and S4 compare against them; --no-ablation skips them)",
    )
    parser.add_argument(
        "--controls",
        action="store_true",
        default=None,
        help="also run the negative controls on the same seed (beta = 0, a = 0, alpha = 0; "
        "K_max = K_min is the fixed-K_min run) and judge every claim on each",
    )
    parser.add_argument(
        "--seeds",
        type=int,
        metavar="N",
        help="run N seeds (--seed, --seed + 1, ...), each in DIR/seed-<n>/, and write per-claim "
        "pass rates and margins to DIR/stats.json and DIR/stats.md (a claim holds at >= 80 %%)",
    )
    parser.add_argument(
        "--ideal",
        action="store_true",
        default=None,
        help="the ideal arm and partner as before claims v2 (no friction, rotor, lag, sensor "
        "noise, delay; exact gravity model; the partner an ideal force source on a clock)",
    )
    parser.add_argument(
        "--effects",
        metavar="LIST",
        help="the sim's non-ideal parts: all (default), none (= --ideal) or a comma list of "
        "friction, rotor, lag, encoder, delay, gravity_model, partner",
    )


def run(parsed: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from bioimp.experiments.arms import ArmRefused, experiment_arm
    from bioimp.experiments.experiment import DEFAULT_DURATION_S, reanalyse
    from bioimp.experiments.launcher import StackError
    from bioimp.runtime.service import setup_logging, stop_on_signals
    from schemas.messages import Gains, Tank

    settings = settings_from_args(ExperimentSettings, parsed)
    keep_env_to_self(ExperimentSettings)
    experiment = parsed.experiment
    setup_logging("info", "experiment")
    if settings.analyse is None:
        try:
            arm = experiment_arm(_model_name(settings.model), experiment)
            preset_name = arm.preset_for(experiment, settings.preset)
        except ArmRefused as exc:
            print(f"bioimp experiment: {exc}", file=sys.stderr)
            return 2
    gains = None
    if settings.gains is not None:
        try:
            gains = Gains.model_validate_json(settings.gains.read_bytes())
        except (OSError, ValidationError) as exc:
            print(f"bioimp experiment: cannot use --gains {settings.gains}: {exc}", file=sys.stderr)
            return 2
    elif settings.analyse is None and preset_name is None:
        gains = arm.gains(None)  # the rule's, set through the gains queryable
    if settings.tank and settings.analyse is None:
        base = gains if gains is not None else arm.gains(preset_name)
        gains = base.model_copy(update={"tank": Tank()})
    duration = (
        settings.duration_s if settings.duration_s is not None else DEFAULT_DURATION_S[experiment]
    )
    if settings.analyse is not None:
        if not (settings.analyse / "summary.json").is_file():
            print(f"bioimp experiment: no summary.json in {settings.analyse}", file=sys.stderr)
            return 2
        started = time.monotonic()
        return _conclude(experiment, settings.analyse, reanalyse(settings.analyse), started)
    from services.robot_sim.nonideal import parse_effects

    figures = arm.name == "baxter-left"  # the non-ideal arm is built on its figures
    effects = "none" if settings.ideal else (settings.effects or ("all" if figures else "none"))
    try:
        if parse_effects(effects) and not figures:
            raise ValueError(
                f"the non-ideal arm is built on Baxter left's figures; --model {arm.name} runs "
                "the ideal arm (--ideal)"
            )
    except ValueError as exc:
        print(f"bioimp experiment: --effects: {exc}", file=sys.stderr)
        return 2
    out = settings.out or Path("runs") / f"{experiment}-{time.strftime('%Y%m%d-%H%M%S')}"
    stop = threading.Event()
    stop_on_signals(stop)
    started = time.monotonic()
    seeds = (
        [settings.seed]
        if settings.seeds is None
        else [settings.seed + i for i in range(settings.seeds)]
    )
    summaries: dict[int, dict[str, Any]] = {}
    stack_failed: list[int] = []
    try:
        for seed in seeds:
            try:
                summaries[seed] = _one(
                    experiment,
                    settings,
                    seed,
                    duration,
                    out if settings.seeds is None else out / f"seed-{seed}",
                    gains,
                    effects,
                    stop,
                    arm,
                    preset_name,
                )
            except StackError as exc:
                print(f"bioimp experiment: seed {seed}: the stack failed: {exc}", file=sys.stderr)
                if settings.seeds is None:
                    return 3
                stack_failed.append(seed)  # not a verdict: the seed is left out and listed
    except KeyboardInterrupt:
        print("bioimp experiment: interrupted; the stack is stopped", file=sys.stderr)
        return 130
    if settings.seeds is None:
        return _conclude(experiment, out, summaries[seeds[0]], started)
    if not summaries:
        return 3
    from bioimp.experiments.stats import write_stats

    stats = write_stats(out, experiment, summaries, stack_failed)
    for row in stats["claims"]:
        print(f"  {row['id']}: {row['holds_text']}")
    print(
        f"{experiment}, {len(seeds)} seeds: "
        f"{'every claim holds' if stats['passed'] else 'SOME CLAIMS DO NOT HOLD'}; "
        f"report {out / 'stats.md'} ({time.monotonic() - started:.0f} s)"
    )
    return 0 if stats["passed"] else 1


def _one(
    experiment: ExperimentName,
    settings: ExperimentSettings,
    seed: int,
    duration: float,
    out: Path,
    gains: Any,
    effects: str,
    stop: threading.Event,
    arm: ExperimentArm,
    preset_name: PresetName | None,
) -> dict[str, Any]:
    from bioimp.experiments.experiment import run_experiment

    return run_experiment(
        experiment,
        seed=seed,
        duration=duration,
        out_dir=out,
        preset_name=preset_name,
        gains=gains,
        arm=arm,
        ablation=settings.ablation,
        stop=stop,
        label=", ".join(
            ([f"gains from {settings.gains.name}"] if settings.gains is not None else [])
            + (
                [f"{arm.arm.name}, gains by the rule for other arms"]
                if preset_name is None and settings.gains is None
                else []
            )
            + (["energy tank"] if settings.tank else [])
        )
        or None,
        rate_hz=settings.rate_hz,
        effects=effects,
        controls=bool(settings.controls),
    )


def _model_name(name: str) -> str:
    """A PATH.urdf made absolute: the sim process resolves it too."""
    return str(Path(name).resolve()) if name.endswith(".urdf") else name


def _conclude(experiment: str, out: Path, summary: dict[str, Any], started: float) -> int:
    for claim in summary["claims"]:
        print(f"  {claim['id']}: {claim['verdict']:4}  {claim['measured']}")
    arm = summary["config"].get("arm") or {"paper": True}
    model = summary["config"].get("model")
    print(
        f"{experiment}"
        + ("" if arm["paper"] else f" on {model} (not the paper's arm)")
        + f": {'all claims hold' if summary['passed'] else 'SOME CLAIMS FAIL'}; "
        f"report {out / 'report.md'} ({time.monotonic() - started:.0f} s)"
    )
    return 0 if summary["passed"] else 1
