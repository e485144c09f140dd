"""Test support: wait on conditions, run bioimp subprocesses and always stop them."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TypeVar

T = TypeVar("T")
REPO = Path(__file__).resolve().parents[1]


def wait_until(condition: Callable[[], T], timeout: float = 10.0, what: str = "condition") -> T:
    """Poll ``condition`` until it returns something truthy; fail with ``what`` on timeout."""
    deadline = time.monotonic() + timeout
    event = threading.Event()
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.1f} s waiting for {what}")
        event.wait(0.01)  # poll interval, not synchronisation: the loop checks the condition


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Proc:
    """A ``bioimp`` subprocess whose output is captured to a file and which is always stopped."""

    def __init__(
        self,
        args: Sequence[str],
        log_dir: Path,
        name: str,
        env: dict[str, str] | None = None,
        python: str | None = None,
        module: str = "bioimp.cli",
        prefix: Sequence[str] = (),
    ) -> None:
        """Run ``python -m module *args``; ``python`` defaults to this interpreter (the gateway
        tests pass a ROS-capable one), ``module`` to the ``bioimp`` CLI. ``prefix`` must exec
        the rest in the same process (e.g. ``ip netns exec NS``), so stopping still works."""
        self.name = name
        self.log_path = log_dir / f"{name}.log"
        self._log = self.log_path.open("wb")
        full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.popen = subprocess.Popen(
            [*prefix, python or sys.executable, "-m", module, *args],
            stdout=self._log,
            stderr=subprocess.STDOUT,
            env=full_env,
            cwd=REPO,
            start_new_session=True,
        )

    @property
    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def alive(self) -> bool:
        return self.popen.poll() is None

    def wait_output(self, text: str, timeout: float = 20.0) -> None:
        wait_until(
            lambda: text in self.output or not self.alive(),
            timeout,
            f"{self.name} to print {text!r}",
        )
        assert text in self.output, f"{self.name} exited early:\n{self.output[-3000:]}"

    def signal(self, sig: int) -> None:
        if self.alive():
            self.popen.send_signal(sig)

    def stop(self, timeout: float = 5.0) -> int:
        """SIGTERM, then SIGKILL after ``timeout``; returns the exit code."""
        if self.alive():
            self.popen.send_signal(signal.SIGTERM)
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.popen.pid, signal.SIGKILL)
                self.popen.wait(5)
        self._log.close()
        return int(self.popen.returncode)

    def kill(self) -> None:
        if self.alive():
            os.killpg(self.popen.pid, signal.SIGKILL)
            self.popen.wait(5)
