"""Both experiments with the energy tank at its default size (``--tank``), over the real
processes on the ideal arm (``--ideal``): the claims D1-D3 and S1-S3 as first defined (v1)
still hold, and the tank was really on."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from schemas.messages import Tank
from tests.bioimp.test_experiments_stack import IDEAL, RUN_TIMEOUT_S, measured, verdicts
from tests.support import Proc, wait_until


def run(procs: Callable[..., Proc], out: Path, *args: str) -> dict[str, Any]:
    proc = procs("experiment", *args, *IDEAL, "--tank", "--out", str(out), name=f"exp-{out.name}")
    wait_until(lambda: not proc.alive(), RUN_TIMEOUT_S, f"bioimp experiment {' '.join(args)}")
    proc.stop()
    summary: dict[str, Any] = json.loads((out / "summary.json").read_text())
    assert verdicts(summary) and all(v == "pass" for v in verdicts(summary).values()), measured(
        summary
    )
    assert summary["runs"]["adaptive"]["gains"]["tank"] == Tank().model_dump()
    return summary


def tank_levels(path: Path) -> list[float]:
    levels = []
    with path.open("rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            if channel.topic.endswith("/adaptation"):
                levels.append(json.loads(message.data)["tank_level_j"])
    return levels


@pytest.mark.timeout(3 * RUN_TIMEOUT_S)
def test_the_claims_hold_with_the_tank_on(procs: Callable[..., Proc], tmp_path: Path) -> None:
    disturbance = run(procs, tmp_path / "d", "disturbance", "--duration-s", "21", "--seed", "1")
    assert verdicts(disturbance) == {"D1": "pass", "D2": "pass", "D3": "pass"}
    sawing = run(procs, tmp_path / "s", "sawing", "--duration-s", "10", "--seed", "1")
    assert verdicts(sawing) == {"S1": "pass", "S2": "pass", "S3": "pass"}
    for name in ("d", "s"):
        levels = tank_levels(tmp_path / name / "run.mcap")
        assert levels and all(level is not None for level in levels)
        # Above the floor throughout: at the default size the tank never had to cut K or u.
        assert min(levels) > Tank().floor_j, (name, min(levels))
