"""One experiment end to end: run the stack (per ablation variant), analyse, report."""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Final, TextIO

from mcap.reader import make_reader

from bioimp.experiments.arms import ExperimentArm, experiment_arm
from bioimp.experiments.claims_v2 import CONTROLS, control_gains
from bioimp.experiments.launcher import StackConfig, run_stack
from bioimp.experiments.report import RunResult, build
from schemas.messages import Gains
from schemas.presets import ExperimentName, preset

DEFAULT_DURATION_S: Final = {"disturbance": 25.0, "sawing": 30.0}
"""disturbance: the partner shakes from 2 to 16 s, then 9 s show the relaxation (D2 needs
release + 4 s + 1 s). sawing: 14 complete 0.5 Hz cycles after the partner starts at 1 s."""


def fixed(gains: Gains, stiffness: list[float]) -> Gains:
    """The same law with K pinned: k_min = k_max = ``stiffness`` (u still learns)."""
    return gains.model_copy(update={"k_min": list(stiffness), "k_max": list(stiffness)})


def variants(gains: Gains, ablation: bool, controls: bool = False) -> dict[str, Gains]:
    """The runs of one seed: the law; with ``ablation`` fixed K_min and fixed K_max; with
    ``controls`` the negative controls (claims_v2.CONTROLS; ``kfixed``, K_max = K_min, is the
    fixed-K_min run itself, so it is run once)."""
    out = {"adaptive": gains}
    if ablation or controls:
        out["fixed_k_min"] = fixed(gains, gains.k_min)
    if ablation:
        out["fixed_k_max"] = fixed(gains, gains.k_max)
    if controls:
        for control in CONTROLS:
            if control != "kfixed":
                out[control] = control_gains(gains, control)
    return out


def recorder_metadata(path: Path) -> dict[str, str]:
    with path.open("rb") as f:
        for record in make_reader(f).iter_metadata():
            if record.name == "bioimp.recorder":
                return dict(record.metadata)
    return {}


class ProgressBar:
    """A one-line bar on a terminal; on a pipe, a line per 10 % so logs stay short."""

    def __init__(self, label: str, stream: TextIO = sys.stderr, width: int = 30) -> None:
        self.label = label
        self.stream = stream
        self.width = width
        self.tty = stream.isatty()
        self._first: tuple[float, float] | None = None
        self._last_decile = -1

    def __call__(self, done: float, total: float) -> None:
        fraction = min(1.0, done / total) if total > 0 else 1.0
        now = time.monotonic()
        # The rate since the first report: the sim's start-up is not simulated time.
        if self._first is None and done > 0:
            self._first = (now, done)
        rate = ""
        if self._first is not None and now > self._first[0] and done > self._first[1]:
            rate = f"{(done - self._first[1]) / (now - self._first[0]):.1f}x real time"
        filled = int(round(fraction * self.width))
        line = (
            f"{self.label} [{'#' * filled}{'.' * (self.width - filled)}] "
            f"{done:5.1f}/{total:.1f} s simulated {rate}"
        )
        if self.tty:
            self.stream.write("\r" + line + ("\n" if fraction >= 1.0 else ""))
            self.stream.flush()
        elif int(fraction * 10) > self._last_decile:
            self._last_decile = int(fraction * 10)
            print(line, file=self.stream, flush=True)


def run_experiment(
    experiment: ExperimentName,
    *,
    seed: int,
    duration: float,
    out_dir: Path,
    preset_name: str | None,
    gains: Gains | None,
    ablation: bool,
    stop: threading.Event,
    say: Callable[[str], None] = print,
    label: str | None = None,
    rate_hz: float = 1000.0,
    effects: str = "none",
    controls: bool = False,
    arm: ExperimentArm | None = None,
) -> dict[str, Any]:
    """``arm``: the arm to run on (default baxter-left); ``preset_name`` is the controller's
    ``--preset`` (``gains``, when given, are set over it before the first state); None for an
    arm without one: the controller starts from the disturbance preset and ``gains`` (the
    rule's) are set over it."""
    out_dir.mkdir(parents=True, exist_ok=True)
    arm = arm or experiment_arm("baxter-left", experiment)
    start = preset_name or "disturbance"
    base = gains if gains is not None else preset(start)
    runs: dict[str, RunResult] = {}
    for name, variant in variants(base, ablation, controls).items():
        mcap = out_dir / ("run.mcap" if name == "adaptive" else f"run-{name}.mcap")
        config = StackConfig(
            scenario=experiment,
            seed=seed,
            duration_s=duration,
            preset=start,
            mcap=mcap,
            log_dir=out_dir / "logs" / name,
            # The preset as the controller loads it needs no set; anything else goes through
            # the gains queryable before the first state.
            gains=None if variant == preset(start) else variant,
            rate_hz=rate_hz,
            effects=effects,
            robot=arm.robot,
            model=arm.name,
            latch_posture=variant.q_desired is None,
        )
        say(
            f"{experiment} [{name}]: starting router, recorder, controller, sim (seed {seed}"
            + ("" if arm.name == "baxter-left" else f", arm {arm.name}")
            + ")"
        )
        load_average = round(os.getloadavg()[0], 2)
        stack = run_stack(config, stop, ProgressBar(f"{experiment} [{name}]"))
        runs[name] = RunResult(
            variant=name,
            mcap=mcap,
            gains=variant,
            wall_s=stack.wall_s,
            recorder=recorder_metadata(mcap),
            exit_codes=stack.exit_codes,
            cpu_s=stack.cpu_s,
            load_average=load_average,
            cpus=stack.cpus,
        )
    say(f"{experiment}: analysing {', '.join(r.mcap.name for r in runs.values())}")
    config_out = {
        "seed": seed,
        "duration_s": duration,
        "preset": preset_name,
        "ablation": ablation,
        "custom_gains": gains is not None,
        "label": label,
        "rate_hz": rate_hz,
        "effects": effects,
        "controls": controls,
        "model": arm.name,
        "robot": arm.robot,
        "arm": {"title": arm.title, "paper": arm.paper, "joints": list(arm.arm.joints)},
    }
    return build(out_dir, experiment, config_out, runs)


def reanalyse(out_dir: Path) -> dict[str, Any]:
    """Analyse the recordings of an earlier run again (e.g. after a threshold changed)."""
    previous = json.loads((out_dir / "summary.json").read_text())
    runs = {
        name: RunResult(
            variant=name,
            mcap=out_dir / run["mcap"],
            gains=Gains.model_validate(run["gains"])
            if "gains" in run
            else preset(previous["config"]["preset"]).model_copy(
                update={key: run[key] for key in ("k_min", "k_max", "beta")}
            ),
            wall_s=run["wall_s"],
            recorder=run.get("recorder") or recorder_metadata(out_dir / run["mcap"]),
            exit_codes=run["exit_codes"],
            cpu_s=run.get("cpu_s", {}),
            load_average=run.get("load_average"),
            cpus=run.get("cpus", {}),
        )
        for name, run in previous["runs"].items()
    }
    return build(out_dir, previous["experiment"], previous["config"], runs)
