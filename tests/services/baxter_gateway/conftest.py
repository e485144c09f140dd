"""ROS-side fixtures: a ROS-capable interpreter and a real rosmaster per test module.

The project's .venv cannot import rospy (Debian ships it for /usr/bin/python3 only), so the
gateway and the emulator run as subprocesses of the ROS interpreter: $BIOIMP_ROS_PYTHON, or
the repository's .venv-ros (made by ./dev when python3-rospy is installed).
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Iterator

import pytest

from bioimp.ops.process import PORT_ATTEMPTS, port_taken
from tests.services.baxter_gateway.ros_stack import STARTUP_S, RosMaster, master_answers
from tests.support import free_port, venv_python, wait_until

NO_ROS = (
    "no ROS-capable Python: set BIOIMP_ROS_PYTHON, or install python3-rospy python3-sensor-msgs "
    "python3-std-msgs python3-rosmaster and run ./dev (it creates .venv-ros)"
)


def find_ros_python() -> str | None:
    return venv_python(
        "BIOIMP_ROS_PYTHON",
        ".venv-ros",
        ("rospy", "sensor_msgs", "std_msgs", "genpy", "zenoh", "pybullet", "bioimp"),
    )


@pytest.fixture(scope="session")
def ros_python() -> str:
    python = find_ros_python()
    if python is None:
        pytest.skip(NO_ROS)
    return python


@pytest.fixture(scope="module")
def ros_master(ros_python: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[RosMaster]:
    """A real ``rosmaster --core`` on a free loopback port, stopped after the module."""
    executable = shutil.which("rosmaster") or "/usr/bin/rosmaster"
    log_dir = tmp_path_factory.mktemp("roslog")
    for attempt in range(1, PORT_ATTEMPTS + 1):
        port = free_port()
        uri = f"http://127.0.0.1:{port}"
        master = RosMaster(uri, log_dir)
        log_path = log_dir / f"rosmaster-{attempt}.log"
        with log_path.open("wb") as log:
            proc = subprocess.Popen(
                [ros_python, executable, "--core", "-p", str(port)],
                stdout=log,
                stderr=subprocess.STDOUT,
                env={**os.environ, **master.env},
                start_new_session=True,
            )
        wait_until(
            lambda u=uri, p=proc: master_answers(u) or p.poll() is not None, STARTUP_S, "rosmaster"
        )
        if proc.poll() is None:
            break
        output = log_path.read_text(errors="replace")
        if attempt == PORT_ATTEMPTS or not port_taken(output):
            raise AssertionError(f"rosmaster exited at start:\n{output[-3000:]}")
    try:
        yield master
    finally:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
