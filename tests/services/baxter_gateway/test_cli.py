"""ROS stays optional: only the two gateway packages import it (rospy for Baxter, rclpy for
ros2_control arms), and without rospy the Baxter gateway says how."""

from __future__ import annotations

import ast
import importlib.util
import json
import subprocess
from collections.abc import Callable

import pytest

from tests.support import REPO, Proc

ROS_MODULES = {"rospy", "genpy", "genmsg", "rosgraph", "sensor_msgs", "std_msgs", "rclpy"}
GATEWAYS = (
    REPO / "services" / "baxter_gateway",
    REPO / "services" / "ros2_gateway",
    REPO / "tests" / "services" / "ros2_gateway",  # its client runs in .venv-ros2, as a child
)
ROS_SIDE_FILES = (REPO / "bench" / "ros2_probe.py",)
"""Run in .venv-ros2 as a child of `bioimp bench ros2`, like the emulator."""


def test_nothing_outside_the_gateway_imports_ros() -> None:
    offenders = []
    for folder in ("bioimp", "schemas", "services", "bench", "tests"):
        for path in (REPO / folder).rglob("*.py"):
            if any(gateway in path.parents for gateway in GATEWAYS) or path in ROS_SIDE_FILES:
                continue
            text = path.read_text()
            if not any(module in text for module in ROS_MODULES):
                continue
            for node in ast.walk(ast.parse(text, str(path))):
                names = (
                    [a.name for a in node.names]
                    if isinstance(node, ast.Import)
                    else [node.module or ""]
                    if isinstance(node, ast.ImportFrom)
                    else []
                )
                offenders += [f"{path}: {n}" for n in names if n.split(".")[0] in ROS_MODULES]
    assert offenders == []


@pytest.mark.skipif(
    importlib.util.find_spec("rospy") is not None, reason="this interpreter has rospy"
)
def test_gateway_without_rospy_exits_non_zero_saying_how_to_install_it(
    procs: Callable[..., Proc],
) -> None:
    proc = procs("gateway", name="gateway-no-ros")
    assert proc.popen.wait(60) == 3
    out = proc.output
    assert "cannot import ROS 1" in out
    assert (
        "apt-get install python3-rospy python3-sensor-msgs python3-std-msgs python3-rosmaster"
        in out
    )
    assert "/usr/bin/python3 -m venv --system-site-packages .venv-ros" in out
    assert "./dev" in out


def test_the_cli_and_help_never_import_rospy_even_where_it_exists(ros_python: str) -> None:
    script = """
import json, sys
from bioimp.cli import build_parser
from services.baxter_gateway import emulator
parser = build_parser()
emulator.build_parser()
(commands,) = [a for a in parser._actions if hasattr(a, "choices") and a.choices and "gateway" in a.choices]
print(json.dumps({
    "rospy": sorted(m for m in sys.modules if m.split(".")[0] == "rospy"),
    "help": commands.choices["gateway"].format_help(),
}))
"""
    done = subprocess.run(
        [ros_python, "-c", script], capture_output=True, text=True, cwd=REPO, timeout=120
    )
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["rospy"] == []
    for option in ("--side", "--ros-master-uri", "--suppress-gravity-compensation",
                   "--state-rate-hint-hz", "--robot", "--connect"):  # fmt: skip
        assert option in result["help"]
