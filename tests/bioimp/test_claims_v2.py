"""Claims v2 in-process: the law's rise thresholds, the controls, the statistics' rules, and
every designated control failing its claim on a short non-ideal sawing run (ArmSim and the
law in one process; the same over the real stack: test_experiments_v2.py)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bioimp.experiments import inprocess
from bioimp.experiments.claims_v2 import (
    CONTROLS,
    control_gains,
    evaluate_v2,
    rise_threshold,
    thresholds,
)
from bioimp.experiments.experiment import fixed as fixed_gains
from bioimp.experiments.stats import aggregate
from bioimp.experiments.stats import main as stats_main
from schemas.presets import preset


def test_rise_threshold_is_where_the_law_starts_to_stiffen() -> None:
    gains = preset("disturbance")
    eps = rise_threshold(gains)
    for j, beta in enumerate(gains.beta):
        grow = beta * eps[j] - gains.a / (1.0 + gains.b * eps[j])  # dK per tick at eps*
        assert grow == pytest.approx(0.0, abs=1e-12)
        assert beta * 1.01 * eps[j] > gains.a / (1.0 + gains.b * 1.01 * eps[j])
    np.testing.assert_allclose(eps[[0, 3]], [0.0618, 0.0232], atol=1e-4)
    assert math.isinf(rise_threshold(control_gains(gains, "beta0"))[0])
    assert rise_threshold(control_gains(gains, "a0"))[0] == 0.0


def test_controls_remove_one_part_of_the_law_each() -> None:
    gains = preset("sawing")
    assert control_gains(gains, "beta0").beta == [0.0] * 7
    assert control_gains(gains, "a0").a == 0.0
    kfixed = control_gains(gains, "kfixed")
    assert kfixed.k_max == kfixed.k_min == gains.k_min
    assert control_gains(gains, "alpha0").alpha == [0.0] * 7
    with pytest.raises(ValueError):
        control_gains(gains, "gamma0")
    for cid in ("D1", "D2", "D3", "A1", "S1", "S2", "S3", "S4"):
        assert thresholds()[cid]["controls"], f"{cid} has no designated control"
        assert set(thresholds()[cid]["controls"]) <= set(CONTROLS)


def test_every_designated_control_fails_its_sawing_claim() -> None:
    gains = preset("sawing")
    seconds = 8.0  # the reacting partner completes 4 cycles
    fixed = {
        "fixed_k_min": inprocess.run("sawing", control_gains(gains, "kfixed"), seconds),
        "fixed_k_max": inprocess.run("sawing", fixed_gains(gains, gains.k_max), seconds),
    }
    runs = {"kfixed": fixed["fixed_k_min"]}
    for control in ("beta0", "a0", "alpha0"):
        runs[control] = inprocess.run("sawing", control_gains(gains, control), seconds)
    for control, rec in runs.items():
        for claim in evaluate_v2("sawing", rec, gains, fixed):
            if control in thresholds()[claim.id]["controls"]:
                assert not claim.passed, (control, claim.id, claim.measured)


def summary(verdicts: list[bool], control_passes: list[bool]) -> dict[int, dict[str, Any]]:
    out = {}
    for seed, (ok, control_ok) in enumerate(zip(verdicts, control_passes, strict=True), 1):
        claim = {
            "id": "D1",
            "statement": "s",
            "verdict": "pass" if ok else "FAIL",
            "values": {"margin": 0.1 if ok else -0.1, "controls": ["beta0"]},
        }
        out[seed] = {
            "config": {"effects": "all", "duration_s": 21.0},
            "claims": [claim],
            "controls": {
                "beta0": {"D1": {"verdict": "pass" if control_ok else "FAIL", "margin": 0}}
            },
        }
    return out


def test_a_claim_holds_at_80_percent_of_seeds_and_cannot_fail_if_its_control_passes() -> None:
    eight = aggregate("disturbance", summary([True] * 8 + [False] * 2, [False] * 10))
    row = eight["claims"][0]
    assert row["holds"] and row["pass_rate"] == 0.8 and row["failing_seeds"] == [9, 10]
    assert row["margin"] == {"min": -0.1, "median": 0.1, "max": 0.1} and eight["passed"]
    seven = aggregate("disturbance", summary([True] * 7 + [False] * 3, [False] * 10))
    assert not seven["claims"][0]["holds"] and not seven["passed"]
    weak = aggregate("disturbance", summary([True] * 10, [True] * 8 + [False] * 2))
    assert weak["claims"][0]["cannot_fail"] == ["beta0"] and not weak["passed"]


def test_stats_over_seeds_run_separately_merge_their_summaries(tmp_path: Path) -> None:
    paths = []
    for seed, one in summary([True] * 8 + [False] * 2, [False] * 10).items():
        one.update(experiment="disturbance", config={**one["config"], "seed": seed})
        paths.append(tmp_path / f"seed-{seed}.json")
        paths[-1].write_text(json.dumps(one))
    assert stats_main([str(tmp_path / "out"), *map(str, paths)]) == 0
    merged = json.loads((tmp_path / "out" / "stats.json").read_text())
    assert merged["seeds"] == list(range(1, 11)) and merged["claims"][0]["failing_seeds"] == [9, 10]
    with pytest.raises(SystemExit):  # a seed twice would count it twice
        stats_main([str(tmp_path / "again"), str(paths[0]), str(paths[0])])
