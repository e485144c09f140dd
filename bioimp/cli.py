"""The ``bioimp`` console script: one subcommand per service and job.

Each subcommand lives in its own module exposing ``add_arguments(parser)`` and ``run(args)``;
modules are imported when the parser is built, so they must stay light (no pybullet, no rospy
at import time).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

COMMANDS: dict[str, tuple[str, str]] = {
    "router": ("bioimp.ops.router", "run a Zenoh router (default: listen on tcp/127.0.0.1:7447)"),
    "sim": ("services.robot_sim.cli", "simulate Baxter's left arm with a human partner (pybullet)"),
    "controller": ("services.controller.cli", "run the biomimetic law at 1 kHz"),
    "supervisor": ("services.supervisor.cli", "REST API and dashboard for gains, limits, e-stop"),
    "gateway": ("services.baxter_gateway.cli", "bridge a real Baxter over ROS 1 to the contract"),
    "ros2-gateway": (
        "services.ros2_gateway.cli",
        "bridge a ros2_control arm (effort interface) over ROS 2 to the contract",
    ),
    "record": ("services.recorder.cli", "record bioimp/** into an MCAP file"),
    "up": ("bioimp.ops.up", "start the whole local stack (router, sim, controller, supervisor)"),
    "certs": ("bioimp.ops.secure", "a CA, certificates per identity, mutual-TLS + ACL configs"),
    "health": (
        "bioimp.ops.health",
        "check that services are alive (liveliness through the router)",
    ),
    "experiment": ("bioimp.experiments.cli", "reproduce the paper's experiments, with a report"),
    "bench": ("bench.cli", "benchmarks: law, transport, loop, lockstep"),
    "soak": ("bioimp.ops.soak", "long realtime run with gain changes and perturbations"),
    "schemas": ("schemas.cli", "export the message JSON Schemas"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="bioimp",
        description=(
            "Online bio-inspired impedance adaptation for a Baxter arm, as Zenoh services. "
            "Every service connects to a Zenoh router (default tcp/127.0.0.1:7447); "
            "`bioimp up` starts everything locally."
        ),
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module_name, help_text) in COMMANDS.items():
        module = importlib.import_module(module_name)
        command = sub.add_parser(
            name,
            help=help_text,
            description=(module.__doc__ or help_text).strip(),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        module.add_arguments(command)
        command.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return int(args._run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
