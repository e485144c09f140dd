"""Test support: wait on conditions, run bioimp subprocesses and always stop them."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TypeVar

from bioimp.experiments.launcher import PORT_ATTEMPTS, free_port, port_taken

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


def gone(pid: int) -> bool:
    """No such process, or only its zombie is left (dead, waiting for whoever reaps it)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


class PortTaken(AssertionError):
    """A child could not listen: another process took the port ``free_port()`` had found."""


def on_free_port(start: Callable[[int], T], attempts: int = PORT_ATTEMPTS) -> T:
    """``start(port)`` on a free port, again on another one while it raises PortTaken.

    ``start`` starts the child and waits until it listens (``Proc.wait_output`` raises
    PortTaken when the child says the port was taken).
    """
    for attempt in range(1, attempts + 1):
        try:
            return start(free_port())
        except PortTaken:
            if attempt == attempts:
                raise
    raise AssertionError("unreachable")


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
        """Wait until it prints ``text``; PortTaken (and stopped) if it could not listen."""
        wait_until(
            lambda: text in (out := self.output) or not self.alive() or port_taken(out),
            timeout,
            f"{self.name} to print {text!r}",
        )
        out = self.output
        if text not in out and port_taken(out):
            self.stop()
            raise PortTaken(f"{self.name}: its port was taken:\n{out[-1500:]}")
        assert text in out, f"{self.name} exited early:\n{out[-3000:]}"

    def signal(self, sig: int) -> None:
        if self.alive():
            self.popen.send_signal(sig)

    def _exited(self) -> bool:
        """Whether it exited, without reaping it: until reaped, its zombie keeps the process
        group id from being reused, so a SIGKILL to the group reaches only its own."""
        if self.popen.returncode is not None:
            return True
        try:
            return (
                os.waitid(os.P_PID, self.popen.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT)
                is not None
            )
        except ChildProcessError:
            return self.popen.poll() is not None

    def stop(self, timeout: float = 5.0) -> int:
        """SIGTERM, SIGKILL after ``timeout``; then SIGKILL to what is left of its process
        group (what it started and left behind). Returns its exit code."""
        if not self._exited():
            self.popen.send_signal(signal.SIGTERM)
            deadline = time.monotonic() + timeout
            pause = threading.Event()
            while not self._exited() and time.monotonic() < deadline:
                pause.wait(0.01)
        with contextlib.suppress(ProcessLookupError, PermissionError):  # nothing left
            os.killpg(self.popen.pid, signal.SIGKILL)
        self.popen.wait(5)
        self._log.close()
        return int(self.popen.returncode)

    def kill(self) -> None:
        if not self._exited():
            os.killpg(self.popen.pid, signal.SIGKILL)
            self.popen.wait(5)
