"""Child processes of a benchmark: started with their output in a log file, always stopped.

Every child dies with the benchmark (``ChildSetup``: PR_SET_PDEATHSIG), so a benchmark killed
with SIGKILL leaves no router or peer behind; stopping one stops its whole process group.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

from bioimp.experiments.launcher import PORT_ATTEMPTS, ChildSetup, free_port, port_taken


class BenchProcessError(RuntimeError):
    """A child exited early or never became ready; the message carries its log's tail."""


class Child:
    def __init__(
        self,
        name: str,
        argv: Sequence[str],
        log_dir: Path,
        setup: Callable[[], None] | None = None,
    ) -> None:
        """``setup`` runs in the child before exec: a ``ChildSetup`` (e.g. ``chain_setup()``:
        CPUs, SCHED_BATCH); by default one that only ties the child's life to ours."""
        self.name = name
        self.log_path = log_dir / f"{name}.log"
        self._log = self.log_path.open("wb")
        self.popen = subprocess.Popen(
            list(argv),
            stdout=self._log,
            stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
            start_new_session=True,
            preexec_fn=setup or ChildSetup(),
        )

    @property
    def pid(self) -> int:
        return self.popen.pid

    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def alive(self) -> bool:
        return self.popen.poll() is None

    def wait_output(self, text: str, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        pause = threading.Event()
        while text not in self.output():
            if not self.alive():
                raise BenchProcessError(f"{self.name} exited early:\n{self.output()[-3000:]}")
            if time.monotonic() > deadline:
                raise BenchProcessError(
                    f"{self.name} did not print {text!r} within {timeout:.0f} s:\n"
                    f"{self.output()[-3000:]}"
                )
            pause.wait(0.05)

    def wait_exit(self, timeout: float) -> int:
        try:
            return int(self.popen.wait(timeout))
        except subprocess.TimeoutExpired:
            raise BenchProcessError(
                f"{self.name} still running after {timeout:.0f} s:\n{self.output()[-3000:]}"
            ) from None

    def stop(self, timeout: float = 5.0) -> int | None:
        """SIGTERM, SIGKILL after ``timeout``; then SIGKILL to what is left of its group."""
        if self.alive():
            self.popen.send_signal(signal.SIGTERM)
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.popen.wait(timeout)
        with contextlib.suppress(ProcessLookupError, PermissionError):  # nothing left
            os.killpg(self.popen.pid, signal.SIGKILL)
        self.popen.wait(5)
        self._log.close()
        return self.popen.returncode


class Children:
    """Start children in order; stop them in reverse order on exit, whatever happened."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self._started: list[Child] = []

    def bioimp(self, name: str, *args: str, setup: Callable[[], None] | None = None) -> Child:
        return self.python(name, "-m", "bioimp.cli", *args, setup=setup)

    def python(self, name: str, *args: str, setup: Callable[[], None] | None = None) -> Child:
        return self.command(name, [sys.executable, *args], setup)

    def command(
        self, name: str, argv: Sequence[str], setup: Callable[[], None] | None = None
    ) -> Child:
        """Any command line (e.g. a service under another interpreter)."""
        child = Child(name, argv, self.log_dir, setup)
        self._started.append(child)
        return child

    def stop_all(self) -> None:
        while self._started:
            self._started.pop().stop()


@contextlib.contextmanager
def children(log_dir: Path) -> Iterator[Children]:
    group = Children(log_dir)
    try:
        yield group
    finally:
        group.stop_all()


def start_router(group: Children) -> tuple[str, Child]:
    """A real ``bioimp router`` on a free loopback port (another one if that was taken
    before the router listened); returns its endpoint."""
    for attempt in range(1, PORT_ATTEMPTS + 1):
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        router = group.bioimp("router", "router", "--listen", endpoint)
        try:
            router.wait_output("router ready")
            return endpoint, router
        except BenchProcessError:
            if attempt == PORT_ATTEMPTS or not port_taken(router.output()):
                raise
    raise AssertionError("unreachable")


def ensure_alive(*children: Child) -> None:
    for child in children:
        if not child.alive():
            raise BenchProcessError(
                f"{child.name} exited with {child.popen.returncode}:\n{child.output()[-3000:]}"
            )


def wait_for(
    condition: Callable[[], object], timeout: float, what: str, watch: Sequence[Child] = ()
) -> None:
    """Poll ``condition`` (every 20 ms) while the watched children live."""
    deadline = time.monotonic() + timeout
    pause = threading.Event()
    while not condition():
        ensure_alive(*watch)
        if time.monotonic() > deadline:
            tails = "".join(f"\n--- {c.name}:\n{c.output()[-1500:]}" for c in watch)
            raise BenchProcessError(f"timed out after {timeout:.0f} s waiting for {what}{tails}")
        pause.wait(0.02)
