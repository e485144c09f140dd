"""Bridge a real Baxter (SDK 1.2.0, ROS 1) to the same Zenoh contract the simulator serves.

Publishes bioimp/{robot}/joint_state from /robot/joint_states (mapped by name, S0..W2, at the
robot's rate; with --robots one robot id per arm), forwards bioimp/{robot}/joint_command to
/robot/limb/<side>/joint_command in TORQUE_MODE after its own saturation, serves the robot
side of the limits and e-stop queryables, turns /robot/state into EStop and
bioimp/{robot}/status/robot, and declares bioimp/{robot}/health/robot. Without commands for command_timeout_s it stops forwarding and
Baxter holds its angles. Needs rospy (Debian's python3-rospy): see docs/gateway.md.

Without a robot: `.venv-ros/bin/python -m services.baxter_gateway.emulator` serves Baxter's
topics over the pybullet arm model.
"""

from __future__ import annotations

import argparse
import gc
import sys
from typing import get_args

from bioimp.runtime.cli import add_old_spelling, add_service_arguments
from bioimp.runtime.service import run_service
from schemas.robot import Side

EXIT_NO_ROS = 3

HOW_TO_GET_ROS = """\
bioimp gateway: this Python ({python}) cannot import ROS 1 ({error}).
The gateway talks to Baxter through rospy, which Debian packages for its own Python only.
On Debian 12 (bookworm):
  sudo apt-get install python3-rospy python3-sensor-msgs python3-std-msgs python3-rosmaster
then run the gateway from a venv made from Debian's Python with its system site packages:
  ./dev bioimp --help      (./dev creates .venv-ros when python3-rospy is installed), or
  /usr/bin/python3 -m venv --system-site-packages .venv-ros && .venv-ros/bin/pip install -e .
and start it as  .venv-ros/bin/bioimp gateway ...  (see docs/gateway.md)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--side",
        choices=get_args(Side),
        help="which arm: /robot/limb/<side>/... topics and <side>_s0.. joints (default left)",
    )
    parser.add_argument(
        "--robots",
        metavar="ARMS",
        help="both arms of one Baxter, each its own robot id: baxter-left,baxter-right "
        "(replaces --robot and --side). Baxter's stop is the whole robot's: an e-stop on "
        "either arm stops both, and Baxter is reset once no arm's e-stop is latched",
    )
    parser.add_argument(
        "--ros-master-uri",
        metavar="URI",
        help="Baxter's ROS master, e.g. http://011502P0001.local:11311 (default: "
        "$ROS_MASTER_URI, else http://localhost:11311); set ROS_IP to this host's address "
        "on the robot's network so Baxter can reach the gateway",
    )
    parser.add_argument(
        "--suppress-gravity-compensation",
        action="store_true",
        default=None,
        help="switch Baxter's built-in gravity compensation off while commanding torques "
        "(Empty on suppress_gravity_compensation at 20 Hz; Baxter wants > 5 Hz). Default: "
        "leave it on, the controller's torque adds to Baxter's own gravity model",
    )
    parser.add_argument(
        "--state-rate-hint-hz",
        type=float,
        metavar="HZ",
        help="expected /robot/joint_states rate (default 100, Baxter's SDK default): a robot "
        "state is fresh enough to command from for max(state_timeout_s, 5 periods); the "
        "measured rate is checked against it",
    )
    add_old_spelling(parser, "--state-rate-hint", "--state-rate-hint-hz", "HZ")
    add_service_arguments(parser)


def ros_import_error() -> str | None:
    """Why rospy and the message packages cannot be imported here, or None if they can."""
    try:
        import rospy  # noqa: F401
        import sensor_msgs.msg  # noqa: F401
        import std_msgs.msg  # noqa: F401
    except ImportError as exc:
        return str(exc)
    return None


def run(args: argparse.Namespace) -> int:
    error = ros_import_error()
    if error is not None:
        print(HOW_TO_GET_ROS.format(python=sys.executable, error=error), file=sys.stderr)
        return EXIT_NO_ROS
    from .service import main
    from .settings import GatewaySettings

    code = run_service(GatewaySettings, args, main, "gateway")
    exit_quickly()
    return code


def exit_quickly() -> None:
    """Everything is closed: spare the interpreter's final collections over rospy's many
    objects. On a busy machine they took 0.9-4.2 s after the last atexit handler, 0.2-0.8 s
    with the GC frozen (the process must be gone within about a second of SIGTERM)."""
    gc.freeze()
    gc.disable()
