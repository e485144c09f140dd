"""Short versions of both experiments over the real processes on the ideal arm (``--ideal``),
asserting the claims as first defined (claims v1, ``claims_v1`` in summary.json): ``--ideal``
reproduces the verdicts the project had before the non-ideal arm.

Same mechanics as ``bioimp experiment`` (router, recorder, controller, lockstep sim, each a
process of its own), shorter runs: disturbance to 21 s (the shaking lasts 2-16 s and D2 needs
release + 4 s + 1 s), sawing to 10 s (4 complete cycles). A law without adaptation (beta = 0,
set through the controller's gains queryable) must fail D1 and S1: with it no joint's K moves.
Claims v2 on the non-ideal arm, with their negative controls: test_experiments_v2.py.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from bioimp.experiments.recording import load
from schemas import preset
from services.robot_sim.scenarios import Disturbance
from tests.support import REPO, Proc, wait_until

RUN_TIMEOUT_S = 240.0
"""A generous bound for one short run on a loaded 2-core machine (typically 15-40 s)."""


IDEAL = ("--ideal", "--no-ablation")
"""Today's experiment as it was: the ideal arm and partner, no fixed-K runs."""


def experiment(
    procs: Callable[..., Proc], out: Path, *args: str, timeout: float = RUN_TIMEOUT_S
) -> tuple[int, dict[str, Any]]:
    proc = procs("experiment", *args, "--out", str(out), name=f"experiment-{out.name}")
    wait_until(lambda: not proc.alive(), timeout, f"bioimp experiment {' '.join(args)}")
    code = proc.stop()
    assert (out / "summary.json").is_file(), proc.output[-4000:]
    return code, json.loads((out / "summary.json").read_text())


def verdicts(summary: dict[str, Any], key: str = "claims_v1") -> dict[str, str]:
    return {c["id"]: c["verdict"] for c in summary[key]}


def measured(summary: dict[str, Any], key: str = "claims_v1") -> str:
    return "\n".join(f"{c['id']} {c['verdict']}: {c['measured']}" for c in summary[key])


def info_counts(path: Path) -> dict[str, int]:
    result = subprocess.run(
        [sys.executable, "-m", "bioimp.cli", "record", "--info", str(path)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    rows = [line.split() for line in result.stdout.splitlines() if line.startswith("  bioimp/")]
    return {row[0].rsplit("/", 1)[1]: int(row[2]) for row in rows}


def beta_zero(name: str, tmp_path: Path) -> Path:
    path = tmp_path / f"{name}-beta0.json"
    gains = preset(name).model_copy(update={"beta": [0.0] * 7})
    path.write_text(gains.model_dump_json())
    return path


def test_disturbance_reproduces_fig3(procs: Callable[..., Proc], tmp_path: Path) -> None:
    out = tmp_path / "disturbance"
    code, summary = experiment(
        procs, out, "disturbance", "--duration-s", "21", "--seed", "1", *IDEAL
    )
    assert verdicts(summary) == {"D1": "pass", "D2": "pass", "D3": "pass"}, measured(summary)
    assert summary["config"]["effects"] == "none"
    run = summary["runs"]["adaptive"]
    assert run["integrity"]["lossless"], run["integrity"]
    assert run["exit_codes"] == {"sim": 0, "controller": 0, "recorder": 0, "router": 0}
    if len(os.sched_getaffinity(0)) > 1:  # the serial chain on one CPU, the listeners apart
        cpus = run["cpus"]
        assert cpus["sim"] == cpus["controller"] and len(cpus["sim"]) == 1
        assert not set(cpus["sim"]) & set(cpus["recorder"])
    # Lockstep: every state answered by exactly one command and one adaptation message.
    counts = info_counts(out / "run.mcap")
    assert counts["joint_state"] == counts["joint_command"] == counts["adaptation"] == 21_001
    assert run["integrity"]["messages"]["ticks"] == 21_001
    report = (out / "report.md").read_text()
    assert "](fig3_disturbance.png)" in report and (out / "fig3_disturbance.png").stat().st_size > 0


def test_the_mirrored_right_arm_passes_d1_to_d3(procs: Callable[..., Proc], tmp_path: Path) -> None:
    """Issue #18's done-when: ``--model baxter-right``, the left test's run (21 s, seed 1, the
    ideal arm, the paper's disturbance preset) over the same real processes. The thresholds are
    the left arm's, unchanged (claims.py for v1, thresholds_v2.toml for v2): the right arm is the
    left's mirror image shaken with the mirrored force, so the same claims must hold on it. One
    run serves every assertion (CI's time)."""
    out = tmp_path / "right"
    code, summary = experiment(
        procs, out, "disturbance", "--model", "baxter-right", "--duration-s", "21", "--seed", "1",
        *IDEAL,
    )  # fmt: skip
    assert verdicts(summary) == {"D1": "pass", "D2": "pass", "D3": "pass"}, measured(summary)
    v2 = {k: v for k, v in verdicts(summary, "claims").items() if k in ("D1", "D2", "D3")}
    assert v2 == {"D1": "pass", "D2": "pass", "D3": "pass"}, measured(summary, "claims")
    config = summary["config"]
    assert (config["model"], config["robot"], config["arm"]["paper"]) == (
        "baxter-right", "baxter-right", True,
    )  # fmt: skip
    assert config["arm"]["joints"][0] == "right_s0"
    run = summary["runs"]["adaptive"]
    assert run["integrity"]["lossless"] and run["integrity"]["messages"]["ticks"] == 21_001
    assert run["gains"]["k_max"] == preset("disturbance").k_max  # the paper's preset
    # What the partner did, as recorded: the left arm's force for the seed with y negated (a
    # ScenarioState at sim_time t tells the force of the physics step just before t).
    rec = load(out / "run.mcap", "baxter-right")
    left = Disturbance(1)
    steps = np.round(rec.scenario_t / left.dt).astype(int) - 1
    expected = np.array([left.force_at(max(s, 0) * left.dt) for s in steps]) * [1.0, -1.0, 1.0]
    assert np.abs(rec.force).max() > 10.0
    np.testing.assert_allclose(rec.force, expected, atol=1e-9)
    report = (out / "report.md").read_text()
    assert "the simulated Baxter right arm" in report and "The claims are the paper's" in report
    assert (out / "fig3_disturbance.png").stat().st_size > 0


def test_sawing_reproduces_fig5(procs: Callable[..., Proc], tmp_path: Path) -> None:
    out = tmp_path / "sawing"
    code, summary = experiment(procs, out, "sawing", "--duration-s", "10", "--seed", "1", *IDEAL)
    claims = {c["id"]: c for c in summary["claims_v1"]}
    assert verdicts(summary) == {"S1": "pass", "S2": "pass", "S3": "pass"}, measured(summary)
    s1 = claims["S1"]["values"]
    partner = s1["partner_hz"]
    assert s1["cycles"] >= 4
    # S1, E1 and W1: K rises and falls in every cycle, at the partner's frequency.
    for joint in ("S1", "E1", "W1"):
        assert s1["joints"][joint]["cycles_swinging"] == 1.0, s1["joints"][joint]
        assert abs(s1["joints"][joint]["frequency_hz"] - partner) <= 0.15 * partner
    s3 = claims["S3"]["values"]
    assert s3["sustain_ratio"] >= 0.7 and min(s3["strokes_m"]) >= 0.05
    # The partner relaxes (no force) and the robot brings the saw back.
    assert min(s3["return_fraction"]) >= 0.5 and max(s3["relax_force_ratio"]) < 0.3
    assert summary["runs"]["adaptive"]["integrity"]["lossless"]
    assert "](fig5_sawing.png)" in (out / "report.md").read_text()


def test_a_law_that_does_not_adapt_fails_d1_and_s1(
    procs: Callable[..., Proc], tmp_path: Path
) -> None:
    code, summary = experiment(
        procs,
        tmp_path / "d-beta0",
        "disturbance",
        "--duration-s",
        "4.5",
        "--gains",
        str(beta_zero("disturbance", tmp_path)),
        *IDEAL,
    )
    assert code == 1 and verdicts(summary)["D1"] == "FAIL", measured(summary)
    assert summary["runs"]["adaptive"]["beta"] == [0.0] * 7
    d1 = next(c for c in summary["claims_v1"] if c["id"] == "D1")["values"]["joints"]
    assert all(joint["rise_s"] is None for joint in d1.values()), d1  # K never left K_min
    code, summary = experiment(
        procs,
        tmp_path / "s-beta0",
        "sawing",
        "--duration-s",
        "7.5",
        "--gains",
        str(beta_zero("sawing", tmp_path)),
        *IDEAL,
    )
    assert code == 1 and verdicts(summary)["S1"] == "FAIL", measured(summary)
    s1 = next(c for c in summary["claims_v1"] if c["id"] == "S1")["values"]["joints"]
    assert all(joint["cycles_swinging"] == 0.0 for joint in s1.values()), s1
