"""Child processes, one way for everything that starts them: ``bioimp up``, experiments, soak,
benchmarks and the tests.

A :class:`Child` runs in a process group (a session) of its own, so that a Ctrl-C in the
terminal reaches only its parent, which stops children in the order it chooses, and stopping
one signals its whole group: nothing it spawned is left behind. It dies with its parent
(``PR_SET_PDEATHSIG``, the fork race guarded: :class:`ChildSetup`), writes stdout and stderr
to one log file, may be pinned to CPUs and run SCHED_BATCH, is reaped with its CPU seconds, and
stops with SIGTERM, then SIGKILL of the group after a timeout.

Readiness: a service is ready when its liveliness token ``bioimp/{robot}/health/{name}``
appears (:meth:`Child.wait_alive`); only the router, which declares no token (it is the bus
the tokens travel on), is ready when it prints its ready line (:meth:`Child.wait_output`).
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, TypeVar

if TYPE_CHECKING:
    import zenoh

log = logging.getLogger("bioimp.ops.process")
T = TypeVar("T")

PR_SET_PDEATHSIG = 1
STOP_TIMEOUT_S = 5.0
"""SIGTERM, then SIGKILL of the group after this; services stop within 1 s by contract."""
PORT_ATTEMPTS = 5
"""Free ports tried by ``on_free_port`` before giving up."""


# --- in the child, between fork and exec -------------------------------------------------

_libc = ctypes.CDLL(None, use_errno=True)
_prctl = _libc.prctl
_sched_setaffinity = _libc.sched_setaffinity
_sched_setscheduler = _libc.sched_setscheduler
"""Resolved in the parent: between fork and exec the child (forked from a process with Zenoh
threads) must do as little as possible, so it makes these calls on ready-made arguments and
nothing else."""
_NO_PRIORITY = ctypes.c_int(0)
"""struct sched_param for SCHED_BATCH, which takes priority 0."""


def _cpu_mask(cpus: frozenset[int]) -> ctypes.Array[ctypes.c_uint64]:
    mask = (ctypes.c_uint64 * (max(cpus) // 64 + 1))()
    for cpu in cpus:
        mask[cpu // 64] |= 1 << (cpu % 64)
    return mask


class ChildSetup:
    """Runs in the child before exec: SIGTERM when the parent dies (leaving no stack behind;
    exits at once if the parent died before prctl took effect), the CPUs it may use and, if
    asked, SCHED_BATCH; every thread it starts inherits both.

    The kernel sends the death signal when the *thread* that forked exits, so a parent that
    starts children from a short-lived thread must not use this (``bioimp up`` starts every
    child on the thread that supervises them).
    """

    def __init__(self, cpus: frozenset[int] | None = None, batch: bool = False) -> None:
        self._mask = None if cpus is None else _cpu_mask(cpus)
        self._batch = batch
        self._parent_pid = os.getpid()

    def __call__(self) -> None:
        _prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM))
        if os.getppid() != self._parent_pid:  # the parent died before prctl: nobody will tell us
            os._exit(1)
        if self._mask is not None:
            _sched_setaffinity(0, ctypes.sizeof(self._mask), self._mask)
        if self._batch:
            _sched_setscheduler(0, os.SCHED_BATCH, ctypes.byref(_NO_PRIORITY))


# --- placement ---------------------------------------------------------------------------

DIRECT_LINK = ("--mode", "peer", "--listen", "tcp/127.0.0.1:0")
"""The real-time pair (and the experiments' recorder) run as Zenoh peers: they find each
other through the router (gossip), then every state, command and adaptation message takes a
direct loopback link instead of two hops through the router, which then carries nothing of
the loop (its CPU time over an experiment fell from 5.4 s to 0.4 s; lockstep ran ~30 % faster,
the realtime loop's answered share rose from 92 % to 99.5 %: docs/benchmarks.md)."""


def pair_placement(
    allowed: frozenset[int] | None = None,
) -> tuple[frozenset[int] | None, frozenset[int] | None]:
    """(CPUs of the real-time pair, CPUs of everything else); (None, None) on one CPU.

    The pair is the robot side and the controller. They hand each state and command to each
    other and are never busy at the same time, so one CPU serves both; on one CPU every
    hand-off (Zenoh's receive thread, the loop thread, the answer) is a local wake-up, while
    across CPUs each one wakes another CPU, which on this 2-vCPU VM costs ~100 us (a raw Zenoh
    ping-pong of two processes: 3 200 round trips/s free, 15 600/s on one CPU). The router,
    supervisor and recorder take the other CPUs, so they never delay the pair. Used for the
    lockstep experiments and for the realtime stack of ``bioimp up`` (docs/benchmarks.md).
    """
    allowed = frozenset(os.sched_getaffinity(0)) if allowed is None else allowed
    if len(allowed) < 2:
        return None, None
    pair = frozenset({max(allowed)})
    return pair, allowed - pair


def chain_setup() -> ChildSetup:
    """The pre-exec setup of a lockstep-chain process (the experiments' sim and controller,
    and the benchmarks that measure them): on the pair's CPU, SCHED_BATCH.

    With SCHED_BATCH a woken thread waits for the running one to block instead of preempting
    it, so a hand-off is one context switch, not three (the woken thread would preempt the
    waker only to wait for the GIL it holds); ~15 % more steps/s on this VM."""
    return ChildSetup(pair_placement()[0], batch=True)


# --- ports -------------------------------------------------------------------------------


def free_port() -> int:
    """A loopback port free now. Another process may take it before the child listens on it:
    start the child through ``on_free_port``."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def port_taken(output: str) -> bool:
    """Whether a child's output says it could not listen because the port was taken.

    Zenoh and uvicorn report the bind failure only as text; both quote the OS's EADDRINUSE
    message, which is what this looks for.
    """
    return "address already in use" in output.lower()


class ChildFailed(RuntimeError):
    """A child exited early or never became ready; the message carries its log's tail."""


class PortTaken(ChildFailed):
    """A child could not listen: another process took the port ``free_port()`` had found."""


def on_free_port(start: Callable[[int], T], attempts: int = PORT_ATTEMPTS) -> T:
    """``start(port)`` on a free port, again on another one while it raises PortTaken
    (``Child.wait_output`` / ``wait_alive`` raise it when the child says so)."""
    for attempt in range(1, attempts + 1):
        try:
            return start(free_port())
        except PortTaken:
            if attempt == attempts:
                raise
    raise AssertionError("unreachable")


# --- a child -----------------------------------------------------------------------------


def describe_exit(code: int) -> str:
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


def bioimp_argv(*args: str, python: str | None = None) -> list[str]:
    """A bioimp subcommand under this very interpreter (the same environment as ours)."""
    return [python or sys.executable, "-m", "bioimp.cli", *args]


class Child:
    """One child process in its own group, its output in ``log_path``; see the module doc.

    ``setup`` replaces the default ``ChildSetup(cpus, batch)``; ``header`` is written to the
    log before the child starts (with ``append``, one line per start of a restarted service).
    ``die_with_parent=False`` (and no CPUs, no batch) runs no Python between fork and exec:
    the tests' children, forked from a pytest process full of Zenoh threads, hung there.
    Raises OSError when the program cannot be started.
    """

    def __init__(
        self,
        name: str,
        argv: Sequence[str],
        log_path: Path,
        *,
        env: dict[str, str] | None = None,
        cwd: Path | None = None,
        cpus: frozenset[int] | None = None,
        batch: bool = False,
        setup: Callable[[], None] | None = None,
        append: bool = False,
        header: str | None = None,
        die_with_parent: bool = True,
    ) -> None:
        self.name = name
        if setup is None and (die_with_parent or cpus is not None or batch):
            setup = ChildSetup(cpus, batch)
        self.argv = list(argv)
        self.cpus = cpus
        """The CPUs it (every thread of it) runs on; None: wherever the OS puts it."""
        self.log_path = log_path
        with log_path.open("ab" if append else "wb") as out:  # the child keeps its own copy
            if header is not None:
                out.write(header.encode())
                out.flush()
            self.popen = subprocess.Popen(
                self.argv,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
                env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
                cwd=cwd,
                start_new_session=True,
                preexec_fn=setup,
            )
        self.started_at = time.monotonic()
        self.cpu_s: float | None = None
        """CPU seconds (user + system) it used, with the children it waited for; once reaped."""

    @property
    def pid(self) -> int:
        return self.popen.pid

    @property
    def returncode(self) -> int | None:
        """Its exit code once reaped (negative: killed by that signal)."""
        return self.popen.returncode

    def exited(self) -> bool:
        """Whether it exited, without reaping it: until reaped, its zombie keeps the process
        group id from being reused, so a signal to the group reaches only its own."""
        if self.popen.returncode is not None:
            return True
        try:
            return (
                os.waitid(os.P_PID, self.popen.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT)
                is not None
            )
        except ChildProcessError:  # reaped by someone else (Popen.wait)
            return self.popen.poll() is not None

    def alive(self) -> bool:
        return not self.exited()

    def signal_group(self, sig: int) -> None:
        """Send ``sig`` to its whole group, unless it is reaped already."""
        if self.popen.returncode is None:
            with contextlib.suppress(ProcessLookupError, PermissionError):  # gone already
                os.killpg(self.popen.pid, sig)

    def reap(self) -> int:
        """SIGKILL what is left of its group (the leader too if it still runs), collect its
        exit code and CPU seconds."""
        if self.popen.returncode is not None:
            return self.popen.returncode
        self.signal_group(signal.SIGKILL)
        try:
            _pid, status, usage = os.wait4(self.popen.pid, 0)
        except ChildProcessError:  # reaped by someone else (Popen.wait): no usage left to read
            return self.popen.wait()
        self.popen.returncode = os.waitstatus_to_exitcode(status)
        self.cpu_s = usage.ru_utime + usage.ru_stime
        return self.popen.returncode

    def wait_exit(self, timeout_s: float) -> int | None:
        """Its exit code (reaped) once it exits within ``timeout_s``; None if it still runs."""
        deadline = time.monotonic() + timeout_s
        pause = threading.Event()
        while not self.exited():
            if time.monotonic() >= deadline:
                return None
            pause.wait(0.01)
        return self.reap()

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> int:
        """SIGTERM to its group, SIGKILL after ``timeout_s``; then SIGKILL to what is left of
        its group (what it started and left behind). Returns its exit code."""
        if not self.exited():
            self.signal_group(signal.SIGTERM)
            if self.wait_exit(timeout_s) is None:
                log.warning("%s did not stop within %.0f s: killing it", self.name, timeout_s)
        return self.reap()

    def kill(self) -> int:
        """SIGKILL its group now; returns its exit code."""
        return self.reap()

    @property
    def output(self) -> str:
        """Everything it wrote so far (stdout and stderr)."""
        try:
            return self.log_path.read_text(errors="replace")
        except FileNotFoundError:
            return ""

    def tail(self, chars: int = 3000) -> str:
        return self.output[-chars:]

    def failure(self, what: str) -> ChildFailed:
        """ChildFailed (PortTaken if it says its port was taken) for exiting before ``what``."""
        out = self.output
        code = self.popen.returncode
        how = "" if code is None else f" ({describe_exit(code)})"
        if port_taken(out):
            return PortTaken(f"{self.name}: its port was taken:\n{out[-1500:]}")
        return ChildFailed(f"{self.name} exited early{how}, before {what}:\n{out[-3000:]}")

    def wait_output(
        self, text: str, timeout_s: float = 30.0, stop: threading.Event | None = None
    ) -> None:
        """Wait until it prints ``text`` (the router's ready line: it has no token)."""
        wait_for(
            lambda: text in self.output, timeout_s, f"{self.name} to print {text!r}", [self], stop
        )

    def wait_alive(
        self,
        session: zenoh.Session,
        key: str,
        timeout_s: float = 60.0,
        stop: threading.Event | None = None,
        watch: Sequence[Child] = (),
    ) -> None:
        """Wait until the liveliness token ``key`` (``keys.health(robot, name)``) is declared,
        while it (and ``watch``) run."""
        from bioimp.runtime.bus import watch_liveliness  # not for `bioimp up`'s start: no Zenoh

        up = threading.Event()

        def on_change(_key: str, is_alive: bool) -> None:
            if is_alive:
                up.set()

        sub = watch_liveliness(session, key, on_change)
        try:
            wait_for(up.is_set, timeout_s, f"{self.name}'s token {key}", [self, *watch], stop)
        finally:
            sub.undeclare()


def router_on_free_port(
    start: Callable[[str], Child], timeout_s: float = 60.0, stop: threading.Event | None = None
) -> tuple[str, Child]:
    """``start(endpoint)`` starts a ``bioimp router`` listening there; again on another free
    port while the port was taken. Returns (endpoint, router) once it printed its ready line:
    the router declares no liveliness token (it is the bus the tokens travel over)."""

    def on_port(port: int) -> tuple[str, Child]:
        endpoint = f"tcp/127.0.0.1:{port}"
        router = start(endpoint)
        router.wait_output("router ready", timeout_s, stop)
        return endpoint, router

    return on_free_port(on_port)


def ensure_alive(*children: Child) -> None:
    """ChildFailed (with its log's tail) for the first of ``children`` that exited."""
    for child in children:
        if child.exited():
            child.reap()
            raise child.failure("it was stopped")


def wait_for(
    condition: Callable[[], object],
    timeout_s: float,
    what: str,
    watch: Sequence[Child] = (),
    stop: threading.Event | None = None,
) -> None:
    """Poll ``condition`` (every 20 ms) while every watched child runs: ChildFailed if one
    exits or on timeout (with their logs' tails), KeyboardInterrupt once ``stop`` is set (the
    caller's stop stands for a Ctrl-C)."""
    deadline = time.monotonic() + timeout_s
    pause = threading.Event()
    while not condition():
        for child in watch:
            if child.exited():
                child.reap()
                raise child.failure(what)
        if stop is not None and stop.is_set():
            raise KeyboardInterrupt
        if time.monotonic() > deadline:
            tails = "".join(f"\n--- {c.name}:\n{c.tail(1500)}" for c in watch)
            raise ChildFailed(f"timed out after {timeout_s:.0f} s waiting for {what}{tails}")
        (stop or pause).wait(0.02)


class Group:
    """Children started in order and stopped in reverse, whatever happened (``with``)."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.started: list[Child] = []

    def __enter__(self) -> Group:
        return self

    def __exit__(
        self, _t: type[BaseException] | None, _e: BaseException | None, _tb: TracebackType | None
    ) -> None:
        self.stop_all()

    def command(
        self,
        name: str,
        argv: Sequence[str],
        setup: Callable[[], None] | None = None,
        *,
        cpus: frozenset[int] | None = None,
        batch: bool = False,
        env: dict[str, str] | None = None,
        cwd: Path | None = None,
    ) -> Child:
        """Any command line, logging to ``log_dir/<name>.log``."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        child = Child(
            name, argv, self.log_dir / f"{name}.log", env=env, cwd=cwd, cpus=cpus, batch=batch,
            setup=setup,
        )  # fmt: skip
        self.started.append(child)
        return child

    def python(self, name: str, *args: str, setup: Callable[[], None] | None = None) -> Child:
        return self.command(name, [sys.executable, *args], setup)

    def bioimp(
        self,
        name: str,
        *args: str,
        setup: Callable[[], None] | None = None,
        cpus: frozenset[int] | None = None,
        batch: bool = False,
    ) -> Child:
        return self.command(name, bioimp_argv(*args), setup, cpus=cpus, batch=batch)

    def stop_all(self, timeout_s: float = STOP_TIMEOUT_S) -> None:
        """Last started first (in a stack, the robot side stops before what commands it)."""
        while self.started:
            self.started.pop().stop(timeout_s)
