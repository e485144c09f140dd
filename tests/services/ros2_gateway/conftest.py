"""ROS 2 fixtures: the .venv-ros2 interpreter, one ROS domain per test, and the processes.

The project's .venv has no rclpy (PyPI's ROS 2 wheels live in their own venv, made by ./dev),
so the emulator, the watchdog and the test client run as subprocesses of $BIOIMP_ROS2_PYTHON
or the repository's .venv-ros2. Discovery stays on this host (ROS_AUTOMATIC_DISCOVERY_RANGE).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import signal
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.support import REPO, Proc, venv_python, wait_until

STARTUP_S = 90.0
"""Upper bound for a process to come up (seconds normally; imports are slow on a busy box)."""
NO_ROS2 = (
    "no ROS 2 Python: set BIOIMP_ROS2_PYTHON, or run ./dev on x86_64 Linux with CPython "
    "3.11-3.13 (it creates .venv-ros2 with PyPI's ROS 2 wheels)"
)
_domains = itertools.count(1 + os.getpid() % 50)


def find_ros2_python() -> str | None:
    return venv_python(
        "BIOIMP_ROS2_PYTHON",
        ".venv-ros2",
        ("rclpy", "sensor_msgs", "std_msgs", "pybullet", "bioimp"),
    )


@pytest.fixture(scope="session")
def ros2_python() -> str:
    python = find_ros2_python()
    if python is None:
        pytest.skip(NO_ROS2)
    return python


@pytest.fixture
def ros_env(tmp_path: Path) -> dict[str, str]:
    """A ROS domain of this test's own (ids 1..100: the range every RMW maps to ports)."""
    return {
        "ROS_DOMAIN_ID": str(next(_domains) % 100 + 1),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp",
        "ROS_LOG_DIR": str(tmp_path / "roslog"),
    }


def events(proc: Proc | Client, after: int = 0) -> list[dict[str, Any]]:
    """The JSON event lines a process printed, from index ``after``."""
    out = []
    for line in proc.output.splitlines():
        if line.startswith('{"event"'):
            with contextlib.suppress(json.JSONDecodeError):  # a line still being written
                out.append(json.loads(line))
    return out[after:]


def wait_event(
    proc: Proc | Client, event: str, after: int = 0, timeout: float = 30.0, **fields: Any
) -> dict[str, Any]:
    """The first event named ``event`` (with ``fields``) from index ``after``."""
    found = wait_until(
        lambda: [
            e for e in events(proc, after)
            if e["event"] == event and all(e.get(k) == v for k, v in fields.items())
        ] or not proc.alive(),
        timeout,
        f"{proc.name}: event {event} {fields}",
    )  # fmt: skip
    assert isinstance(found, list), f"{proc.name} exited:\n{proc.output[-3000:]}"
    return found[0]


class Client:
    """tests/services/ros2_gateway/client.py as a process: requests on stdin, events on stdout."""

    def __init__(
        self, python: str, env: dict[str, str], log_dir: Path, name: str, config: dict[str, Any]
    ) -> None:
        self.name = name
        self.log_path = log_dir / f"{name}.log"
        self._log = self.log_path.open("wb")
        self.popen = subprocess.Popen(
            [python, "-m", "tests.services.ros2_gateway.client"],
            stdin=subprocess.PIPE,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            env={**os.environ, **env, "PYTHONUNBUFFERED": "1", "LINK_CONFIG": json.dumps(config)},
            cwd=REPO,
            start_new_session=True,
        )

    @property
    def output(self) -> str:
        return self.log_path.read_text(errors="replace")

    def alive(self) -> bool:
        return self.popen.poll() is None

    def ask(self, op: str, answer: str, timeout: float = 30.0, **fields: Any) -> dict[str, Any]:
        """Send one request; its answer (the next ``answer`` event)."""
        after = len(events(self))
        assert self.popen.stdin is not None
        self.popen.stdin.write((json.dumps({"op": op, **fields}) + "\n").encode())
        self.popen.stdin.flush()
        return wait_event(self, answer, after, timeout)

    def kill(self) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.popen.pid, signal.SIGKILL)
        self.popen.wait(5)

    def stop(self) -> None:
        if self.alive():
            self.popen.terminate()
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.popen.wait(5)
        self.kill()
        self._log.close()


@pytest.fixture
def ros2(
    ros2_python: str, ros_env: dict[str, str], procs: Callable[..., Proc], tmp_path: Path
) -> Iterator[Ros2]:
    clients: list[Client] = []
    yield Ros2(ros2_python, ros_env, procs, tmp_path, clients)
    for client in reversed(clients):
        client.stop()


class Ros2:
    """Starts the ROS 2 processes of one test in its domain; all are stopped at teardown."""

    def __init__(
        self, python: str, env: dict[str, str], procs: Callable[..., Proc], log_dir: Path,
        clients: list[Client],
    ) -> None:  # fmt: skip
        self.python, self.env, self._procs, self._log_dir = python, env, procs, log_dir
        self._clients = clients

    def _node(self, module: str, name: str, params: dict[str, Any]) -> Proc:
        args = ["--ros-args"]
        for key, value in params.items():
            args += ["-p", f"{key}:={json.dumps(value)}"]
        proc = self._procs(*args, name=name, env=self.env, python=self.python, module=module)
        wait_event(proc, "ready", timeout=STARTUP_S)
        return proc

    def emulator(self, **params: Any) -> Proc:
        return self._node("services.ros2_gateway.emulator", "emulator", params)

    def watchdog(self, **params: Any) -> Proc:
        return self._node("services.ros2_gateway.watchdog", "watchdog", params)

    def client(self, name: str = "client", **config: Any) -> Client:
        client = Client(
            self.python, self.env, self._log_dir, f"{name}-{len(self._clients)}", config
        )
        self._clients.append(client)
        wait_event(client, "ready", timeout=STARTUP_S)
        return client
