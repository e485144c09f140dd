"""The CI variant of the soak: `bioimp soak --duration-s 20` must pass and print its figures.

The full soak (`bioimp soak --duration-s 600`) is run by hand; docs/reliability.md has its
figures. Both judge the same things: no service exited, every gain change over HTTP was
acknowledged with the next revision, and no service's RSS grew.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from tests.support import Proc, wait_until


def test_short_soak_passes(procs: Callable[..., Proc], tmp_path: Path) -> None:
    figures_path = tmp_path / "soak.json"
    soak = procs(
        "soak",
        "--duration-s",
        "20",
        "--log-dir",
        str(tmp_path / "logs"),
        "--json",
        str(figures_path),
        name="soak",
    )
    wait_until(lambda: not soak.alive(), 240, "the soak to finish")
    output = soak.output
    assert soak.reap() == 0, f"soak failed:\n{output[-4000:]}"
    figures = json.loads(figures_path.read_text())
    assert figures["gain_writes"] >= 10, figures
    assert figures["gain_acks"] == figures["gain_writes"], figures
    assert figures["perturbations"] >= 5, figures
    assert not figures["exited"], figures
    assert set(figures["rss_growth_mb"]) == {"router", "sim", "controller", "supervisor"}, figures
    # The controller's last 1 Hz status may predate the soak's last acked change.
    assert figures["controller"]["gains_revision"] >= figures["gain_acks"] - 1, figures
    print("\n" + output[output.index("soak:") :])
