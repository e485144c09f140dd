"""Benchmark children never outlive the benchmark, even one killed with SIGKILL."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from tests.support import REPO, gone, wait_until

BENCHMARK = r"""
import sys, threading
from pathlib import Path
from bench.procs import children
with children(Path(sys.argv[1])) as group:
    child = group.python("sleeper", "-c", "import time; time.sleep(600)")
    print(f"child {child.pid}", flush=True)
    threading.Event().wait()
"""


def test_a_child_follows_a_killed_benchmark(tmp_path: Path) -> None:
    log_path = tmp_path / "benchmark.log"
    with log_path.open("wb") as log:
        benchmark = subprocess.Popen(
            [sys.executable, "-c", BENCHMARK, str(tmp_path)],
            stdout=log,
            stderr=subprocess.STDOUT,
            cwd=REPO,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
    try:
        line = wait_until(
            lambda: next(
                (x for x in log_path.read_text().splitlines() if x.startswith("child ")), None
            ),
            60,
            "the benchmark's child",
        )
        pid = int(line.split()[1])
        assert not gone(pid)
        benchmark.kill()  # SIGKILL: the benchmark cannot stop its children itself
        benchmark.wait(5)
        wait_until(lambda: gone(pid), 30, "the child to follow the benchmark")
    finally:
        if benchmark.poll() is None:
            benchmark.kill()
            benchmark.wait(5)
