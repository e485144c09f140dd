"""`bioimp bench all --quick` runs every benchmark end to end and writes well-formed JSON.

Never asserts a timing: figures on a shared machine are noise for a test. It checks that
each benchmark produced its figures, that the processes it started exited cleanly, and that
the law benchmark's two implementations agree.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from tests.support import REPO


def test_bench_all_quick_writes_every_benchmark(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    result = subprocess.run(
        [sys.executable, "-m", "bioimp.cli", "bench", "all", "--quick", "--out", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=480,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    data = json.loads(out.read_text())

    facts = data["machine"]
    assert facts["cores"] >= 1 and facts["cpu"] and facts["python"] and facts["zenoh"]
    assert data["quick"] is True and "error" not in data

    law = data["law"]
    assert law["law"]["count"] == law["reference"]["count"] == law["ticks"]
    assert law["max_disagreement"] <= 1e-9
    assert law["ratio_p50"] > 0

    transport = data["transport"]
    assert transport["state_bytes"] > transport["command_bytes"] > 0
    for phase in ("paced_1khz", "back_to_back"):
        assert transport[phase]["rtt"]["count"] > 0
        assert transport[phase]["rtt"]["p50_us"] <= transport[phase]["rtt"]["max_us"]
    assert transport["back_to_back"]["round_trips_per_s"] > 0

    loop = data["loop"]
    assert loop["commands_matched"] > 0 and loop["latency"]["count"] == loop["commands_matched"]
    assert loop["ratio_p50"] > 0 and loop["on_time_pct"] is not None
    assert all(kib["start"] and kib["end"] for kib in loop["rss_kib"].values())
    assert set(loop["exit_codes"].values()) == {0}

    for link, placement in (("direct", "free"), ("chain", "chain")):
        assert transport[link]["mode"] == "peer" and transport[link]["placement"] == placement
        assert transport[link]["back_to_back"]["round_trips_per_s"] > 0
    runs = data["lockstep"]["runs"]
    assert [(r["scenario"], r["link"]) for r in runs] == [
        ("sawing", "router"),
        ("sawing", "chain"),
    ]
    for run in runs:
        assert run["steps"] > 0 and run["steps_per_s"] > 0 and run["ratio_to_raw"] > 0
        assert run["real_time_factor"] is not None
        assert set(run["exit_codes"].values()) == {0}

    up = data["up"]  # the deployed stack, the loop alone, the raw RTT of the pair's placement
    assert up["raw_rtt_us"]["p50"] > 0
    for phase in (up["loop_alone"], up["deployed"]):
        assert phase["steps"] > 0 and phase["latency_us"]["count"] > 0
    assert up["deployed"]["up_exit_code"] == 0 and up["deployed"]["stream_frames_per_s"] > 0

    assert "transport: raw zenoh ping-pong" in result.stdout
