"""Simulate Baxter's left arm under joint-torque control, with a simulated human partner.

Publishes bioimp/{robot}/joint_state (1 kHz of simulated time, --rate-hz) and bioimp/{robot}/scenario,
consumes bioimp/{robot}/joint_command, and behaves like Baxter's robot side: built-in gravity
compensation on its own channel, torque saturation to the safety limits, joint-limit handling,
a command watchdog that falls back to a damped posture hold, and a latched e-stop. Serves the
limits and e-stop queryables, takes perturbations on bioimp/{robot}/scenario/perturb, and
publishes bioimp/{robot}/status/robot once per second. See docs/robot_sim.md.
"""

from __future__ import annotations

import argparse

from bioimp.runtime.cli import add_old_spelling, add_service_arguments
from bioimp.runtime.service import run_service
from schemas.description import MODEL_NAMES
from schemas.messages import SCENARIOS
from schemas.status import SIM_CLOCKS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--scenario",
        choices=SCENARIOS,
        help="the human partner: disturbance shakes the wrist from 2 s to 16 s (run >= 25 s); "
        "sawing puts a saw in a guide and pulls it every cycle; none (default)",
    )
    parser.add_argument(
        "--clock",
        choices=SIM_CLOCKS,
        help="realtime (default): step at 1 kHz on the wall clock with the freshest command; "
        "lockstep: publish state n, wait for the command answering n, then step "
        "(deterministic, as fast as the controller answers)",
    )
    parser.add_argument(
        "--rate-hz",
        type=float,
        metavar="HZ",
        help="control rate, 50-5000: one state published and one command taken per period "
        "(default 1000); below 1 kHz each period is several 1 ms physics steps with the "
        "command held, above it the physics steps one period",
    )
    add_old_spelling(parser, "--rate", "--rate-hz", "HZ")
    parser.add_argument(
        "--duration-s",
        type=float,
        metavar="S",
        help="stop (exit 0) after S seconds of simulated time (default: run until stopped)",
    )
    add_old_spelling(parser, "--duration", "--duration-s", "S")
    parser.add_argument(
        "--seed",
        type=int,
        metavar="N",
        help="seed of the partner's randomness; same seed, same lockstep run (default 0)",
    )
    parser.add_argument(
        "--gui",
        action="store_true",
        default=None,
        help="open pybullet's window (drag the arm with the mouse); default headless DIRECT",
    )
    parser.add_argument(
        "--no-gravity-compensation",
        dest="gravity_compensation",
        action="store_false",
        default=None,
        help="turn the built-in gravity compensation off (on by default, as on Baxter): the "
        "controller then carries the arm's weight within the torque caps",
    )
    parser.add_argument(
        "--saw-frequency-hz",
        type=float,
        metavar="HZ",
        help="sawing cycles per second, 0.05-5 (default 0.5)",
    )
    add_old_spelling(parser, "--saw-frequency", "--saw-frequency-hz", "HZ")
    parser.add_argument(
        "--effects",
        metavar="LIST",
        help="make the arm and the partner non-ideal: all, none (default: the ideal arm and "
        "force-source partner), or a comma list of friction, rotor, lag, encoder, delay, "
        "gravity_model, partner; each seeded by --seed (docs/robot_sim.md)",
    )
    parser.add_argument(
        "--lockstep-timeout-s",
        type=float,
        metavar="S",
        help="lockstep: how long to wait for a state's command before it counts as missed "
        "(the watchdog then applies, in simulated time); default 1",
    )
    add_old_spelling(parser, "--lockstep-timeout", "--lockstep-timeout-s", "S")
    parser.add_argument(
        "--model",
        metavar="NAME|PATH.urdf",
        help=f"the arm: one of {', '.join(MODEL_NAMES)} or a PATH.urdf (default baxter-left, the "
        "project's figures), any joint count (messages carry the robot's n); the "
        "disturbance scenario runs on any of them (the partner grips the link the last joint "
        "moves; Baxter right gets the mirrored force), sawing needs baxter-left",
    )
    parser.add_argument(
        "--robots",
        metavar="LIST",
        help="one simulated Baxter, both arms in one world: baxter-left,baxter-right, each arm "
        "its own robot id of that name (its own state, commands, limits, e-stop, watchdog, "
        "description, status, perturbations); replaces --robot and --model; scenario none or "
        "disturbance (each arm its own partner), no --effects; sawing stays single-arm",
    )
    add_service_arguments(parser)


def run(args: argparse.Namespace) -> int:
    # Imported here: the CLI parser loads every subcommand module; these pull in pybullet.
    from .service import main
    from .settings import SimSettings

    return run_service(SimSettings, args, main, "sim")
