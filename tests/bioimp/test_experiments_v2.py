"""Claims v2 over the real processes on the non-ideal arm with the partner with a body (the
default of ``bioimp experiment``), with every negative control (``--controls``): each
designated control must fail its claim. Short runs: disturbance 21 s (D2 needs release + 5 s)
and ``--seeds`` on two very short runs. The sawing claims' controls are judged in-process
(tests/bioimp/test_claims_v2.py): the ``--controls`` path over the stack is the same code for
both experiments, so it runs once here, on the disturbance (CI time).

The claims' own verdicts are not asserted here: on this arm several do not hold (that is a
finding, reported in docs/experiments.md), and the test must not pretend otherwise. What is
asserted is that every claim could have failed: its controls fail it.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest

from bioimp.experiments.claims_v2 import CONTROLS, thresholds
from tests.bioimp.test_experiments_stack import RUN_TIMEOUT_S, experiment
from tests.support import Proc


def check_controls(summary: dict, claim_ids: tuple[str, ...]) -> None:  # type: ignore[type-arg]
    assert [c["id"] for c in summary["claims"]] == list(claim_ids)
    assert set(summary["controls"]) == set(CONTROLS)
    for cid in claim_ids:
        for control in thresholds()[cid]["controls"]:
            judged = summary["controls"][control][cid]
            assert judged["verdict"] == "FAIL", (cid, control, judged)
        assert summary["control_check"][cid]["passed_under"] == []
    # The non-ideal arm and the partner with a body ran, and every run was lossless.
    assert summary["config"]["effects"] == "all"
    for run in summary["runs"].values():
        assert run["integrity"]["lossless"] and run["exit_codes"]["sim"] == 0


@pytest.mark.timeout(8 * RUN_TIMEOUT_S)
def test_disturbance_claims_v2_fail_under_each_control(
    procs: Callable[..., Proc], tmp_path: Path
) -> None:
    out = tmp_path / "d"
    _code, summary = experiment(
        procs, out, "disturbance", "--duration-s", "21", "--controls", timeout=6 * RUN_TIMEOUT_S
    )
    check_controls(summary, ("D1", "D2", "D3", "A1"))
    assert set(summary["runs"]) == {
        "adaptive",
        "fixed_k_min",
        "fixed_k_max",
        "beta0",
        "a0",
        "alpha0",
    }
    assert summary["runs"]["beta0"]["beta"] == [0.0] * 7
    report = (out / "report.md").read_text()
    assert "## Negative controls" in report and "| kfixed |" in report


@pytest.mark.timeout(4 * RUN_TIMEOUT_S)
def test_seeds_report_pass_rates_and_margins(procs: Callable[..., Proc], tmp_path: Path) -> None:
    out = tmp_path / "seeds"
    proc = procs(
        "experiment", "disturbance", "--seeds", "2", "--duration-s", "3", "--no-ablation",
        "--out", str(out), name="experiment-seeds",
    )  # fmt: skip
    from tests.support import wait_until

    wait_until(lambda: not proc.alive(), 2 * RUN_TIMEOUT_S, "bioimp experiment --seeds 2")
    assert proc.stop() == 1  # 3 s: nothing measurable, so nothing holds
    stats = json.loads((out / "stats.json").read_text())
    assert stats["seeds"] == [1, 2] and [r["id"] for r in stats["claims"]] == [
        "D1", "D2", "D3", "A1",
    ]  # fmt: skip
    for seed in (1, 2):
        assert (
            json.loads((out / f"seed-{seed}" / "summary.json").read_text())["config"]["seed"]
            == seed
        )
    assert "| D1 |" in (out / "stats.md").read_text()
