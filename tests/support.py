"""Test support: wait on conditions, run bioimp subprocesses (bioimp.ops.process) and always
stop them."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from functools import cache
from pathlib import Path
from typing import TypeVar

from bioimp.ops.process import Child, ChildFailed, PortTaken, free_port, on_free_port

__all__ = ["REPO", "PortTaken", "Proc", "free_port", "gone", "on_free_port", "wait_until"]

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


class Proc(Child):
    """A ``bioimp`` subprocess for tests: a :class:`bioimp.ops.process.Child` run from the
    repository, its output in ``log_dir/<name>.log``; the ``procs`` fixture always stops it."""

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
        argv = [*prefix, python or sys.executable, "-m", module, *args]
        # No pre-exec code (as before the one process module): a controller forked from a
        # test process with Zenoh threads hung before its exec in the fault tests.
        path = log_dir / f"{name}.log"
        super().__init__(name, argv, path, env=env, cwd=REPO, die_with_parent=False)

    def wait_output(  # type: ignore[override]
        self, text: str, timeout: float = 20.0, stop: threading.Event | None = None
    ) -> None:
        """Wait until it prints ``text``: PortTaken if it could not listen, AssertionError if
        it exited or the time ran out."""
        try:
            super().wait_output(text, timeout, stop)
        except PortTaken:
            raise
        except ChildFailed as exc:
            raise AssertionError(str(exc)) from None

    def stop(self, timeout: float = 5.0) -> int:  # type: ignore[override]
        return super().stop(timeout)

    def signal(self, sig: int) -> None:
        """``sig`` to it alone (not its group), e.g. the SIGINT of a Ctrl-C."""
        if self.alive():
            self.popen.send_signal(sig)


@cache
def venv_python(variable: str, venv: str, modules: tuple[str, ...]) -> str | None:
    """The interpreter ``$variable`` names, else ``REPO/venv``'s, if it can find ``modules``
    (located, not imported: importing rospy or rclpy takes seconds on a busy machine)."""
    candidate = os.environ.get(variable) or str(REPO / venv / "bin" / "python")
    if not Path(candidate).is_file():
        return None
    probe = subprocess.run(
        [
            candidate,
            "-c",
            "import importlib.util as u, sys; "
            f"sys.exit(not all(u.find_spec(m) for m in {modules!r}))",
        ],
        capture_output=True,
        timeout=60,
    )
    return candidate if probe.returncode == 0 else None
