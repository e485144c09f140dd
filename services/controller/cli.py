"""Run the biomimetic impedance-adaptation law (the paper's Algorithm 1) against any robot side.

Subscribes to bioimp/{robot}/joint_state, answers with bioimp/{robot}/joint_command (joint
torque) and bioimp/{robot}/adaptation (e, eps, gamma, u, K, D, tau); serves the gains, limits
and e-stop queryables; publishes bioimp/{robot}/status/controller once per second. It cannot
tell a simulator from a real arm. See docs/controller.md.
"""

from __future__ import annotations

import argparse

from bioimp.runtime.cli import add_old_spelling, add_service_arguments
from bioimp.runtime.service import run_service
from schemas.presets import PRESET_NAMES
from schemas.status import CONTROLLER_CLOCKS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--preset",
        choices=PRESET_NAMES,
        help=f"gain preset to start from, the paper's values (default {PRESET_NAMES[0]})",
    )
    parser.add_argument(
        "--clock",
        choices=CONTROLLER_CLOCKS,
        help="state: one tick per JointState received, answered at once (default; lockstep "
        "and realtime sim); internal: own drift-free timer at --rate-hz using the freshest state "
        "(for a robot publishing slower, e.g. a real Baxter at 100 Hz)",
    )
    parser.add_argument(
        "--rate-hz",
        type=float,
        metavar="HZ",
        help="internal clock rate; with the state clock, a tick taking longer than one period "
        "counts as a deadline miss (default 1000)",
    )
    add_old_spelling(parser, "--rate", "--rate-hz", "HZ")
    parser.add_argument(
        "--fault-after",
        type=int,
        metavar="N",
        help="bad states in a row (stale, seq backwards, NaN, wrong length, malformed) before "
        "the lifecycle goes faulted (default 10)",
    )
    parser.add_argument(
        "--latch-posture",
        action="store_true",
        default=None,
        help="hold the posture found at activation (q_desired null) instead of the preset's "
        "neutral pose: the safe choice on a real arm",
    )
    parser.add_argument(
        "--no-realtime",
        dest="realtime",
        action="store_false",
        default=None,
        help="do not ask for SCHED_FIFO, mlockall and a frozen GC (default: ask, fall back "
        "cleanly if refused; status.scheduler says what was obtained)",
    )
    parser.add_argument(
        "--status-period-s",
        type=float,
        metavar="S",
        help="seconds between two status messages (default 1: the contract's 1 Hz)",
    )
    add_old_spelling(parser, "--status-period", "--status-period-s", "S")
    add_service_arguments(parser)


def run(args: argparse.Namespace) -> int:
    # Imported here: the CLI parser loads every subcommand module, and these pull in Zenoh.
    from .service import main
    from .settings import ControllerSettings

    return run_service(ControllerSettings, args, main, "controller")
