"""``bioimp experiment --model``: what applies to which arm, the gains each runs, and a report
on an arm that is not the paper's (in-process runs on the real simulator; the real stack on
the mirrored right arm is in test_experiments_stack.py)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from bioimp.arm.models import model
from bioimp.experiments import inprocess
from bioimp.experiments.arms import ArmRefused, experiment_arm, rule_gains
from bioimp.experiments.recording import load
from bioimp.experiments.report import RunResult, build
from schemas.presets import preset
from tests.support import Proc, wait_until


def test_each_arm_offers_only_its_presets_and_the_rule_reproduces_pandas() -> None:
    assert experiment_arm("baxter-left", "disturbance").preset_for("disturbance") == "disturbance"
    assert experiment_arm("baxter-left", "sawing").preset_for("sawing") == "sawing"
    right = experiment_arm("baxter-right", "disturbance")
    assert right.paper and right.robot == "baxter-right"
    assert right.gains(right.preset_for("disturbance")) == preset("disturbance")
    panda = experiment_arm("panda", "disturbance")
    assert not panda.paper and panda.preset_for("disturbance") == "panda"
    with pytest.raises(
        ArmRefused, match="--preset disturbance is not for panda; its presets: panda"
    ):
        panda.preset_for("disturbance", "disturbance")
    with pytest.raises(ArmRefused, match="not for baxter-right; its presets: disturbance, sawing"):
        right.preset_for("disturbance", "panda")
    ur5 = experiment_arm("ur5", "disturbance")
    assert not ur5.paper and ur5.preset_for("disturbance") == "ur5"
    # The rule (docs/controller.md "Presets for other arms") as code gives the stored presets.
    for name in ("panda", "ur5"):
        ruled, stored = rule_gains(model(name)), preset(name)
        assert ruled.eta == stored.eta and ruled.q_desired is None
        for field in ("k_min", "k_max", "beta", "alpha"):
            assert getattr(ruled, field) == pytest.approx(getattr(stored, field)), field
        assert (ruled.pi, ruled.delta, ruled.a, ruled.b) == (
            stored.pi,
            stored.delta,
            stored.a,
            stored.b,
        )


@pytest.mark.parametrize(
    ("name", "experiment", "reason"),
    [
        ("baxter", "disturbance", "an experiment runs one: baxter-left or baxter-right"),
        ("panda", "sawing", "sawing runs on baxter-left only: the scenario needs the saw's tool"),
        ("baxter-right", "sawing", "and baxter-right defines tool frame 'right_hand_link'"),
    ],
)
def test_an_arm_that_cannot_run_the_experiment_is_refused_with_the_reason(
    name: str, experiment: str, reason: str
) -> None:
    with pytest.raises(ArmRefused, match=reason):
        experiment_arm(name, experiment)  # type: ignore[arg-type]


def test_a_rule_arm_holds_its_own_posture_over_the_stack(
    procs: Callable[..., Proc], tmp_path: Path
) -> None:
    """A PATH.urdf arm has no preset: the rule's gains (q_desired null) are set over the
    controller's start preset and the controller starts latched, so it holds the posture the
    arm stands in, not Baxter's neutral pose (the start preset's q0). A 2 s run (before the
    shaking) over the real processes."""
    path = tmp_path / "myarm.urdf"
    path.write_text(model("panda").urdf)
    arm = experiment_arm(str(path), "disturbance")
    assert (arm.robot, arm.presets, arm.preset_for("disturbance"), arm.paper) == (
        "myarm", (), None, False,
    )  # fmt: skip
    out = tmp_path / "run"
    proc = procs("experiment", "disturbance", "--model", str(path), "--duration-s", "2",
                 "--no-ablation", "--out", str(out), name="experiment")  # fmt: skip
    wait_until(lambda: not proc.alive(), 240, "the 2 s run")
    proc.stop()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["preset"] is None and summary["config"]["robot"] == "myarm"
    assert summary["runs"]["adaptive"]["gains"]["k_max"] == rule_gains(arm.arm).k_max
    rec = load(out / "run.mcap", "myarm")
    start = np.array(arm.arm.default_posture)
    assert np.abs(rec.q_desired - start).max() < 1e-6, "q0 is the posture the arm started in"
    assert np.abs(rec.position[-1] - start).max() < 0.01
    assert "no stored preset" in (out / "report.md").read_text()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("sawing", "--model", "ur5"), "sawing runs on baxter-left only"),
        (("disturbance", "--model", "panda", "--effects", "friction"), "runs the ideal arm"),
    ],
)
def test_the_cli_refuses_before_starting_anything(
    procs: Callable[..., Proc], tmp_path: Path, args: tuple[str, ...], message: str
) -> None:
    out = tmp_path / "refused"
    proc = procs("experiment", *args, "--out", str(out), name="experiment")
    wait_until(lambda: not proc.alive(), 60, "the experiment to refuse")
    assert proc.stop() == 2 and message in proc.output
    assert not out.exists()  # nothing ran


def test_a_report_on_another_arm_has_the_figures_and_says_it_is_not_the_papers(
    tmp_path: Path,
) -> None:
    arm = experiment_arm("panda", "disturbance")
    gains = arm.gains(arm.preset_for("disturbance"))
    rec = inprocess.run("disturbance", gains, 21.0, seed=1, effects="none", model="panda")
    assert rec.joints == model("panda").joints
    config = {"seed": 1, "preset": "panda", "effects": "none", "model": "panda",
              "robot": arm.robot, "arm": {"title": arm.title, "paper": arm.paper}}  # fmt: skip
    run = RunResult("adaptive", tmp_path / "run.mcap", gains, wall_s=1.0)
    summary = build(tmp_path, "disturbance", config, {"adaptive": run}, {"adaptive": rec})
    report = (tmp_path / "report.md").read_text()
    assert (
        "**Not the paper's arm.**" in report
        and "not the paper's arm" in report.split("## Claims")[1]
    )
    assert (tmp_path / "fig3_disturbance.png").stat().st_size > 0
    verdicts = {c["id"]: c["verdict"] for c in summary["claims"]}
    assert verdicts["D1"] == verdicts["D2"] == verdicts["D3"] == "pass", summary["claims"]
    d1 = next(c for c in summary["claims"] if c["id"] == "D1")
    # Proximal is all but the last three joints: the Panda's 1-4, named as the arm names them.
    assert list(d1["values"]["joints"]) == [f"panda_joint{i}" for i in range(1, 5)]
    assert json.loads((tmp_path / "summary.json").read_text())["config"]["arm"]["paper"] is False
    assert np.isfinite(rec.stiffness).all()
