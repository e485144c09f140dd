"""Bridge a ros2_control arm (an effort interface behind a forward command controller) to the
same Zenoh contract the simulator serves.

Publishes bioimp/{robot}/joint_state from /joint_states (matched by name, the contract's seven
joints in S0..W2 order), forwards bioimp/{robot}/joint_command after its own saturation to
/<controller>/commands in the controller's joint order, reads /robot_description, serves the
robot side of the limits and e-stop queryables and declares bioimp/{robot}/health/robot. On
its command watchdog, an e-stop, over-speed and on exit it commands zero efforts (the forward
controller holds them). Needs rclpy from PyPI's ROS 2 wheels: see docs/ros2.md.

Without a robot: `.venv-ros2/bin/python -m services.ros2_gateway.emulator` serves a
ros2_control arm's topics over the pybullet Baxter arm.
"""

from __future__ import annotations

import argparse
import sys

from bioimp.runtime.cli import add_service_arguments
from bioimp.runtime.service import run_service

EXIT_NO_ROS = 3

HOW_TO_GET_ROS2 = """\
bioimp ros2-gateway: this Python ({python}) cannot import ROS 2 ({error}).
The ROS 2 gateway talks to the arm through rclpy, from PyPI's ROS 2 Kilted wheels (x86_64
Linux, CPython 3.11-3.13; no ROS install needed):
  ./dev bioimp --help      (./dev creates .venv-ros2 with the `ros2` extra), or
  python3.11 -m venv .venv-ros2 && .venv-ros2/bin/pip install -e ".[ros2]"
and start it as  .venv-ros2/bin/bioimp ros2-gateway ...  (see docs/ros2.md)."""


def _names(text: str) -> list[str]:
    return [n for n in text.split(",") if n]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--namespace", help="prefix of the ROS topics, e.g. /fr3 (default none)")
    parser.add_argument(
        "--controller", help="forward effort controller name: /<controller>/commands "
        "(default effort_controller)",
    )  # fmt: skip
    parser.add_argument(
        "--joints", type=_names, metavar="J1,..,J7",
        help="the arm's joints in S0..W2 order (default left_s0,..,left_w2)",
    )  # fmt: skip
    parser.add_argument(
        "--command-joints", type=_names, metavar="J1,..",
        help="the forward controller's joint order (default the URDF's)",
    )  # fmt: skip
    parser.add_argument(
        "--ros-domain-id", type=int, metavar="N", help="ROS domain (default $ROS_DOMAIN_ID)"
    )
    parser.add_argument(
        "--state-reliability", choices=["best_effort", "reliable"],
        help="QoS of /joint_states (default best_effort: the newest wins)",
    )  # fmt: skip
    parser.add_argument(
        "--state-rate-hint-hz", type=float, metavar="HZ",
        help="expected /joint_states rate (default 100): a state is fresh enough to command "
        "from for max(state_timeout_s, 5 periods)",
    )  # fmt: skip
    parser.add_argument("--node-name", help="ROS node name (default bioimp_gateway)")
    add_service_arguments(parser)


def ros2_import_error() -> str | None:
    """Why rclpy and the message packages cannot be imported here, or None if they can."""
    try:
        import rclpy  # noqa: F401
        import sensor_msgs.msg  # noqa: F401
        import std_msgs.msg  # noqa: F401
    except ImportError as exc:
        return str(exc)
    return None


def run(args: argparse.Namespace) -> int:
    error = ros2_import_error()
    if error is not None:
        print(HOW_TO_GET_ROS2.format(python=sys.executable, error=error), file=sys.stderr)
        return EXIT_NO_ROS
    from .service import main
    from .settings import Ros2GatewaySettings

    return run_service(Ros2GatewaySettings, args, main, "ros2-gateway")
