"""The disturbance experiment at 500 Hz and 2 kHz against 1 kHz, over the real processes.

The law takes the tick's period (docs/controller.md "The law at any rate") and the sim steps
at the control rate (1 ms physics steps with the command held below 1 kHz), so the paper's
gains, defined at 1 ms, must give the same K(t) at any rate: within max(2 Nm/rad, 5 %) of the
1 kHz run at every 10 ms of the run, and the same D2 settle times within 50 ms.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bioimp.experiments.recording import load
from schemas.robot import JOINT_SUFFIXES
from tests.bioimp.test_experiments_stack import IDEAL, RUN_TIMEOUT_S, measured, verdicts
from tests.support import Proc, wait_until

DURATION_S = 21.0
"""The shaking lasts 2-16 s; D2 needs release + 4 s + 1 s."""
K_ABS_NM_RAD, K_REL = 2.0, 0.05
SETTLE_S = 0.05


def run(procs: Callable[..., Proc], out: Path, rate_hz: int) -> dict[str, Any]:
    args = (
        "disturbance",
        "--duration-s",
        f"{DURATION_S:g}",
        "--seed",
        "1",
        "--rate-hz",
        str(rate_hz),
    )
    proc = procs("experiment", *args, *IDEAL, "--out", str(out), name=f"experiment-{rate_hz}")
    wait_until(lambda: not proc.alive(), 3 * RUN_TIMEOUT_S, f"bioimp experiment at {rate_hz} Hz")
    proc.stop()
    summary: dict[str, Any] = json.loads((out / "summary.json").read_text())
    assert verdicts(summary) == {"D1": "pass", "D2": "pass", "D3": "pass"}, measured(summary)
    assert summary["config"]["rate_hz"] == rate_hz
    states = summary["runs"]["adaptive"]["integrity"]["messages"]["joint_state"]
    assert states == round(DURATION_S * rate_hz) + 1, "one state per period of the rate"
    return summary


def settle_s(summary: dict[str, Any]) -> dict[str, float]:
    d2 = next(c for c in summary["claims_v1"] if c["id"] == "D2")
    return dict(d2["values"]["settle_s"])


@pytest.mark.timeout(9 * RUN_TIMEOUT_S)  # three runs, 25-240 s each on a loaded machine
def test_disturbance_k_of_t_at_500_hz_and_2_khz_matches_1_khz(
    procs: Callable[..., Proc], tmp_path: Path
) -> None:
    summaries = {rate: run(procs, tmp_path / f"d{rate}", rate) for rate in (1000, 500, 2000)}
    grid = np.arange(0.0, DURATION_S, 0.01)
    reference = load(tmp_path / "d1000" / "run.mcap")
    for rate in (500, 2000):
        recording = load(tmp_path / f"d{rate}" / "run.mcap")
        for j, name in enumerate(JOINT_SUFFIXES):
            k_ref = np.interp(grid, reference.t, reference.stiffness[:, j])
            k = np.interp(grid, recording.t, recording.stiffness[:, j])
            off = np.abs(k - k_ref) - np.maximum(K_ABS_NM_RAD, K_REL * k_ref)
            worst = int(off.argmax())
            assert off[worst] <= 0.0, (
                f"{rate} Hz, {name}: K = {k[worst]:.2f} at {grid[worst]:.2f} s, "
                f"1 kHz gives {k_ref[worst]:.2f} Nm/rad"
            )
        reference_settle, settle = settle_s(summaries[1000]), settle_s(summaries[rate])
        for name, value in reference_settle.items():
            assert abs(settle[name] - value) <= SETTLE_S, (rate, name, settle, reference_settle)
