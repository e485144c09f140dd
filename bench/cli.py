"""Benchmarks: how close the system gets to the limits of its law and its transport.

    bioimp bench law|transport|loop|lockstep|up|all [--duration-s S] [--quick] [--out FILE.json]
    bioimp bench up [--duration-s S] [--record] [--baseline-duration-s S]
    bioimp bench ros2 [--duration-s S]   (the ROS 2 bridge; needs .venv-ros2, not in `all`)

Every figure that matters is a ratio of two things measured side by side in the same run,
so a busy or slow machine moves both: law against a literal Algorithm 1 in the same process;
loop latency and lockstep rate against raw zenoh ping-pong through the same router; the
deployed stack (`up`) against the same loop alone and the raw round trip of its placement. Prints a
table and writes JSON with the machine's facts. Never a pass/fail test: see
docs/benchmarks.md for the latest figures and what bounds them.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar, get_args

from pydantic import Field

from bioimp.runtime.cli import add_old_spelling, keep_env_to_self, settings_from_args
from bioimp.runtime.settings import CommandSettings
from schemas.status import RobotBackend

BENCHMARKS = ("law", "transport", "loop", "lockstep", "up")


class BenchSettings(CommandSettings):
    renamed: ClassVar[Mapping[str, str]] = {
        "duration": "duration_s",
        "baseline_duration": "baseline_duration_s",
    }

    duration_s: float | None = Field(
        default=None, gt=0.0, description="Seconds of loop's and lockstep's measured phase."
    )
    quick: bool = Field(default=False, description="A few seconds per benchmark (CI).")
    out: Path = Field(
        default=Path("runs/bench-results.json"), description="Where to write the JSON results."
    )
    keep_logs: Path | None = Field(default=None, description="Keep the children's logs here.")
    record: bool = Field(default=False, description="up: bioimp up --record as well.")
    backend: RobotBackend = Field(
        default="sim", description="up: the robot side (gateway: against the Baxter emulator)."
    )
    baseline_duration_s: float | None = Field(
        default=None, gt=0.0, description="up: seconds of the loop-alone phase."
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "which",
        choices=[*BENCHMARKS, "ros2", "all"],
        help="law: tick cost vs a literal Algorithm 1; transport: raw zenoh RTT; "
        "loop: realtime sim+controller latency vs that RTT; lockstep: steps/s vs the raw "
        "back-to-back rate; up: exactly what `bioimp up` runs plus a dashboard client, "
        "against the same loop alone and the raw RTT of its placement; ros2: `bioimp up "
        "--backend ros2`'s loop through the ROS 2 bridge to the emulated arm (stamp -> "
        "command latency, on-time share at the arm's 500 Hz); all: the first five in turn "
        "(up last), sharing one transport measurement",
    )
    parser.add_argument(
        "--duration-s",
        type=float,
        metavar="S",
        help="seconds of the measured phase of loop, lockstep and up (default: loop and up "
        "60, lockstep 20; with --quick 3); --duration-s 600 is the 10-minute run",
    )
    add_old_spelling(parser, "--duration", "--duration-s", "S")
    parser.add_argument(
        "--quick",
        action="store_true",
        default=None,
        help="a few seconds per benchmark: proves they run (CI), figures are rough",
    )
    parser.add_argument(
        "--out",
        type=Path,
        metavar="FILE.json",
        help="where to write the JSON results (default runs/bench-results.json, git-ignored)",
    )
    parser.add_argument(
        "--record",
        action="store_true",
        default=None,
        help="up: run `bioimp up --record FILE` (a temporary MCAP) as a user recording would",
    )
    parser.add_argument(
        "--backend",
        choices=get_args(RobotBackend),
        help="up: the robot side; gateway runs a rosmaster and the Baxter emulator for it and "
        "reports the controller's internal clock (default sim)",
    )
    parser.add_argument(
        "--baseline-duration-s",
        type=float,
        metavar="S",
        help="up: seconds of the loop-alone phase it is compared with (default: --duration-s, "
        "at most 120; with --quick 3)",
    )
    add_old_spelling(parser, "--baseline-duration", "--baseline-duration-s", "S")
    parser.add_argument(
        "--keep-logs",
        type=Path,
        metavar="DIR",
        help="keep the child processes' logs in DIR (default: a temporary directory)",
    )


def run(parsed: argparse.Namespace) -> int:
    from bench import costs, law, lockstep, loop, ros2, transport, up
    from bench.report import machine, print_table, write_json
    from bioimp.ops.process import ChildFailed, Group, router_on_free_port

    settings = settings_from_args(BenchSettings, parsed)
    keep_env_to_self(BenchSettings)
    which = BENCHMARKS if parsed.which == "all" else (parsed.which,)
    results: dict[str, Any] = {"machine": machine(), "quick": settings.quick}
    facts = results["machine"]
    print(
        f"bioimp bench {parsed.which}{' --quick' if settings.quick else ''} on {facts['cpu']} "
        f"x{facts['cores']} (load {facts['load_average_1m']}), python {facts['python']}, "
        f"zenoh {facts['zenoh']}"
    )
    failed = False
    if "law" in which:
        results["law"] = law.measure(50_000 if settings.quick else 300_000)
        print_table("law: us per tick, 7 joints", law.rows(results["law"]))
    over_zenoh = [name for name in which if name not in ("law", "up", "ros2")]
    with tempfile.TemporaryDirectory(prefix="bioimp-bench-") as tmp:
        log_dir = settings.keep_logs or Path(tmp)
        log_dir.mkdir(parents=True, exist_ok=True)
        with Group(log_dir) as group:
            try:
                if over_zenoh:
                    endpoint, _router = router_on_free_port(
                        lambda at: group.bioimp("router", "router", "--listen", at)
                    )
                    # loop and lockstep are divided by this: it is measured whenever they run.
                    paced_s, b2b_s = (2.0, 1.0) if settings.quick else (15.0, 10.0)
                    results["transport"] = transport.measure_all(group, endpoint, paced_s, b2b_s)
                    print_table(
                        "transport: raw zenoh ping-pong", transport.rows(results["transport"])
                    )
                if "loop" in which or "lockstep" in which:
                    results["costs"] = costs.measure(300 if settings.quick else 5000)
                    print_table(
                        "costs: the stack's own work per tick", costs.rows(results["costs"])
                    )
                if "loop" in which:
                    seconds = settings.duration_s or (3.0 if settings.quick else 60.0)
                    results["loop"] = loop.run(
                        group, endpoint, results["transport"], results["costs"], seconds
                    )
                    print_table("loop: realtime sim + controller", loop.rows(results["loop"]))
                if "lockstep" in which:
                    seconds = settings.duration_s or (3.0 if settings.quick else 20.0)
                    scenarios = ("sawing",) if settings.quick else lockstep.SCENARIOS
                    results["lockstep"] = lockstep.run(
                        group, endpoint, results["transport"], results["costs"], seconds, scenarios
                    )
                    print_table("lockstep: full stack vs raw", lockstep.rows(results["lockstep"]))
                if "up" in which:  # last: it keeps this process off the pair's CPU from then on
                    seconds = settings.duration_s or (3.0 if settings.quick else 60.0)
                    baseline = settings.baseline_duration_s or min(seconds, 120.0)
                    results["up"] = up.run(
                        group,
                        seconds,
                        baseline,
                        settings.record,
                        2.0 if settings.quick else 15.0,
                        settings.backend,
                    )
                    print_table("up: the deployed stack + dashboard", up.rows(results["up"]))
                if "ros2" in which:
                    seconds = settings.duration_s or (5.0 if settings.quick else 60.0)
                    results["ros2"] = ros2.run(group, seconds)
                    print_table("ros2: the bridge to the emulated arm", ros2.rows(results["ros2"]))
            except ChildFailed as exc:
                print(f"bioimp bench: {exc}", file=sys.stderr)
                results["error"] = str(exc)[:4000]
                failed = True
    write_json(settings.out, results)
    print(f"\nwrote {settings.out}")
    return 1 if failed else 0
