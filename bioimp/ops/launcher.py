"""A small process supervisor: start services, restart crashed ones with backoff, stop in order.

Each service runs in a process group (a session) of its own, so that

- a Ctrl-C in the terminal reaches only the launcher, which then stops the services in the
  order it chooses (robot side first) instead of all of them at once, and
- stopping a service signals its whole group: nothing it spawned is left behind.

Children also get ``PR_SET_PDEATHSIG``: if the launcher itself is killed (SIGKILL, OOM), the
kernel sends them SIGTERM, so a dead launcher does not leave a headless robot stack running.
The kernel sends that signal when the *thread* that forked exits, which is why every start and
restart happens on the thread that calls :meth:`Launcher.run`.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

PR_SET_PDEATHSIG = 1
USAGE_ERROR = 2
"""Exit code of argparse and of invalid settings: restarting cannot fix it."""


@dataclass(frozen=True)
class Backoff:
    """Restart delays: ``initial_s`` doubling per consecutive crash up to ``max_s``.

    A service that ran at least ``stable_s`` before crashing starts again from ``initial_s``:
    a crash after an hour of service is not part of a crash loop.
    """

    initial_s: float = 0.5
    max_s: float = 8.0
    stable_s: float = 10.0

    def delay(self, consecutive_crashes: int) -> float:
        return float(min(self.initial_s * 2 ** max(consecutive_crashes - 1, 0), self.max_s))

    def crashes_in_a_row(self, before: int, ran_s: float) -> int:
        """The count after one more crash, of a run that lasted ``ran_s``."""
        return 1 if ran_s >= self.stable_s else before + 1


@dataclass
class Service:
    """One supervised command line; ``stage`` orders shutdown (lower stops first)."""

    name: str
    argv: list[str]
    stage: int = 0
    env: dict[str, str] | None = None
    restart: bool = True
    fatal_exit_codes: frozenset[int] = frozenset({USAGE_ERROR})
    """Exit codes that restarting cannot fix (a bad command line, a missing dependency)."""
    cpus: frozenset[int] | None = None
    """The CPUs it may run on (None: any); see ``pair_placement``."""
    restart_argv: Callable[[int], list[str]] | None = None
    """The command line of start number n >= 2, when a restart must differ (a new file)."""
    popen: subprocess.Popen[bytes] | None = field(default=None, repr=False)
    started_at: float = 0.0
    starts: int = 0
    crashes_in_a_row: int = 0
    restart_at: float | None = None

    @property
    def pid(self) -> int | None:
        return None if self.popen is None else self.popen.pid

    def running(self) -> bool:
        """True until the process has exited; never reaps it (see :func:`reap`)."""
        if self.popen is None or self.popen.returncode is not None:
            return False
        try:
            info = os.waitid(os.P_PID, self.popen.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT)
        except ChildProcessError:
            return self.popen.poll() is None
        return info is None

    def reap(self) -> int:
        """Kill what is left of its group, then collect the exit code.

        Until it is reaped, the exited leader's zombie keeps the group id reserved, so the
        SIGKILL cannot reach an unrelated process that happens to reuse the number.
        """
        assert self.popen is not None
        if self.popen.returncode is None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.popen.pid, signal.SIGKILL)
        return self.popen.wait()


def describe_exit(code: int) -> str:
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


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
    asked, SCHED_BATCH; every thread it starts inherits both."""

    def __init__(self, cpus: frozenset[int] | None = None, batch: bool = False) -> None:
        self._mask = None if cpus is None else _cpu_mask(cpus)
        self._batch = batch
        self._parent_pid = os.getpid()

    def __call__(self) -> None:
        _prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM))
        if os.getppid() != self._parent_pid:
            os._exit(1)
        if self._mask is not None:
            _sched_setaffinity(0, ctypes.sizeof(self._mask), self._mask)
        if self._batch:
            _sched_setscheduler(0, os.SCHED_BATCH, ctypes.byref(_NO_PRIORITY))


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


class Launcher:
    """Start ``services`` in order, keep them running, stop them stage by stage.

    ``say`` receives one human-readable line per event (start, exit, restart, stop).
    """

    def __init__(
        self,
        services: Sequence[Service],
        *,
        log_dir: Path,
        say: Callable[[str], None] = print,
        backoff: Backoff | None = None,
        shutdown_budget_s: float = 2.5,
        stage_reserve_s: float = 0.3,
        poll_s: float = 0.05,
    ) -> None:
        names = [s.name for s in services]
        if len(set(names)) != len(names):
            raise ValueError(f"service names must be unique: {names}")
        self.services = list(services)
        self.log_dir = log_dir
        self.say = say
        self.backoff = backoff or Backoff()
        self.shutdown_budget_s = shutdown_budget_s
        self.stage_reserve_s = stage_reserve_s
        self.poll_s = poll_s
        self.force = threading.Event()
        """Set it (e.g. on a second Ctrl-C) to SIGKILL whatever is still stopping."""
        self.exit_code = 0

    # --- lifecycle ------------------------------------------------------------------------

    def run(self, stop: threading.Event) -> int:
        """Start everything, supervise until ``stop`` is set or a service cannot run, stop all.

        Returns 0, or the exit code of a service that cannot run (see ``fatal_exit_codes``).
        """
        try:
            for service in self.services:
                if self.exit_code == 0:
                    self._start(service)
            while not stop.is_set() and self.exit_code == 0:
                self._supervise_once()
                stop.wait(self.poll_s)
            order = [s.name for s in sorted(self.services, key=lambda s: s.stage) if s.running()]
            self.say(f"stopping, in this order: {', '.join(order)}")
        finally:
            self.shutdown()
        return self.exit_code

    def log_path(self, service: Service) -> Path:
        return self.log_dir / f"{service.name}.log"

    def pids(self) -> dict[str, int]:
        return {s.name: s.pid for s in self.services if s.running() and s.pid is not None}

    def _start(self, service: Service) -> None:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        number = service.starts + 1
        argv = service.argv
        if number > 1 and service.restart_argv is not None:
            argv = service.restart_argv(number)
        with self.log_path(service).open("ab") as log:
            log.write(f"--- start {number}: {' '.join(argv)}\n".encode())
            log.flush()
            try:
                service.popen = subprocess.Popen(
                    argv,
                    stdin=subprocess.DEVNULL,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    env={**os.environ, "PYTHONUNBUFFERED": "1", **(service.env or {})},
                    start_new_session=True,
                    preexec_fn=ChildSetup(service.cpus),
                )
            except OSError as exc:  # no such program, not executable: no retry helps
                self.say(f"{service.name}: cannot start {argv[0]}: {exc}")
                service.restart_at = None
                self.exit_code = 1
                return
        service.started_at = time.monotonic()
        service.starts += 1
        service.restart_at = None
        verb = "started" if service.starts == 1 else "restarted"
        self.say(f"{service.name}: {verb} (pid {service.popen.pid})")

    def _supervise_once(self) -> None:
        now = time.monotonic()
        for service in self.services:
            if service.restart_at is not None:
                if now >= service.restart_at:
                    self._start(service)
                continue
            if service.popen is None or service.running():
                continue
            code = service.reap()
            service.popen = None
            ran_s = now - service.started_at
            last = self._last_log_line(service)
            detail = f" — last output: {last}" if last else ""
            if code in service.fatal_exit_codes or not service.restart:
                self.say(
                    f"{service.name}: exited ({describe_exit(code)}) after {ran_s:.1f} s{detail}; "
                    f"not restarting, see {self.log_path(service)}"
                )
                self.exit_code = code if code in service.fatal_exit_codes else 1
                return
            service.crashes_in_a_row = self.backoff.crashes_in_a_row(
                service.crashes_in_a_row, ran_s
            )
            delay = self.backoff.delay(service.crashes_in_a_row)
            service.restart_at = now + delay
            self.say(
                f"{service.name}: exited ({describe_exit(code)}) after {ran_s:.1f} s{detail}; "
                f"restarting in {delay:.1f} s (crash {service.crashes_in_a_row} in a row)"
            )

    def shutdown(self) -> None:
        """SIGTERM stage by stage, each waited for in turn; SIGKILL whatever outlives the budget.

        A slow stage may use the budget except ``stage_reserve_s`` per stage still to come;
        then the next stage starts anyway, and the final deadline still applies.
        """
        for service in self.services:
            service.restart_at = None
        deadline = time.monotonic() + self.shutdown_budget_s
        stages = sorted({s.stage for s in self.services})
        for index, stage in enumerate(stages):
            members = [s for s in self.services if s.stage == stage and s.running()]
            for service in members:
                self._kill_group(service, signal.SIGTERM)
            later = len(stages) - index - 1
            self._wait_exit(members, deadline - later * self.stage_reserve_s)
        self._wait_exit(self.services, deadline)
        for service in sorted(self.services, key=lambda s: s.stage):
            if service.popen is not None:
                self.say(f"{service.name}: did not stop in time; killing it")
                self._collect(service)

    # --- helpers --------------------------------------------------------------------------

    def _collect(self, service: Service) -> None:
        self.say(f"{service.name}: stopped ({describe_exit(service.reap())})")
        service.popen = None

    def _wait_exit(self, services: Sequence[Service], deadline: float) -> None:
        """Reap (and report) each of ``services`` as it exits, until all did or ``deadline``."""
        while not self.force.is_set():
            for service in services:
                if service.popen is not None and not service.running():
                    self._collect(service)
            if all(s.popen is None for s in services) or time.monotonic() >= deadline:
                return
            self.force.wait(0.01)

    @staticmethod
    def _kill_group(service: Service, sig: int) -> None:
        if service.popen is None or service.popen.returncode is not None:
            return
        with contextlib.suppress(ProcessLookupError, PermissionError):  # gone already
            os.killpg(service.popen.pid, sig)

    def _last_log_line(self, service: Service) -> str:
        try:
            with self.log_path(service).open("rb") as log:
                log.seek(max(0, log.seek(0, os.SEEK_END) - 4096))
                lines = log.read().decode(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return lines[-1][-300:] if lines else ""
