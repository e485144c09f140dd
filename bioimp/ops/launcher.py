"""A small process supervisor: start services, restart crashed ones with backoff, stop in order.

Each service is a :class:`bioimp.ops.process.Child`: its own process group (a Ctrl-C in the
terminal reaches only the launcher, which stops the services robot side first; stopping one
signals its whole group) and ``PR_SET_PDEATHSIG`` (a launcher killed by SIGKILL or the OOM
killer leaves no headless robot stack running). The kernel sends that signal when the
*thread* that forked exits, which is why every start and restart happens on the thread that
calls :meth:`Launcher.run`.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from bioimp.ops.process import Child, describe_exit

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
    """The CPUs it may run on (None: any); see ``bioimp.ops.process.pair_placement``."""
    restart_argv: Callable[[int], list[str]] | None = None
    """The command line of start number n >= 2, when a restart must differ (a new file)."""
    child: Child | None = field(default=None, repr=False)
    """The running (or exited, not yet reaped) process; None between runs."""
    starts: int = 0
    crashes_in_a_row: int = 0
    restart_at: float | None = None

    @property
    def pid(self) -> int | None:
        return None if self.child is None else self.child.pid

    def running(self) -> bool:
        """True until the process has exited; never reaps it."""
        return self.child is not None and self.child.alive()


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
        try:
            service.child = Child(
                service.name,
                argv,
                self.log_path(service),
                env=service.env,
                cpus=service.cpus,
                append=True,
                header=f"--- start {number}: {' '.join(argv)}\n",
            )
        except OSError as exc:  # no such program, not executable: no retry helps
            self.say(f"{service.name}: cannot start {argv[0]}: {exc}")
            service.restart_at = None
            self.exit_code = 1
            return
        service.starts += 1
        service.restart_at = None
        verb = "started" if service.starts == 1 else "restarted"
        self.say(f"{service.name}: {verb} (pid {service.child.pid})")

    def _supervise_once(self) -> None:
        now = time.monotonic()
        for service in self.services:
            if service.restart_at is not None:
                if now >= service.restart_at:
                    self._start(service)
                continue
            if service.child is None or service.running():
                continue
            code = service.child.reap()
            ran_s = now - service.child.started_at
            service.child = None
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
                if service.child is not None:
                    service.child.signal_group(signal.SIGTERM)
            later = len(stages) - index - 1
            self._wait_exit(members, deadline - later * self.stage_reserve_s)
        self._wait_exit(self.services, deadline)
        for service in sorted(self.services, key=lambda s: s.stage):
            if service.child is not None:
                self.say(f"{service.name}: did not stop in time; killing it")
                self._collect(service)

    # --- helpers --------------------------------------------------------------------------

    def _collect(self, service: Service) -> None:
        assert service.child is not None
        self.say(f"{service.name}: stopped ({describe_exit(service.child.reap())})")
        service.child = None

    def _wait_exit(self, services: Sequence[Service], deadline: float) -> None:
        """Reap (and report) each of ``services`` as it exits, until all did or ``deadline``."""
        while not self.force.is_set():
            for service in services:
                if service.child is not None and not service.running():
                    self._collect(service)
            if all(s.child is None for s in services) or time.monotonic() >= deadline:
                return
            self.force.wait(0.01)

    def _last_log_line(self, service: Service) -> str:
        try:
            with self.log_path(service).open("rb") as log:
                log.seek(max(0, log.seek(0, os.SEEK_END) - 4096))
                lines = log.read().decode(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return lines[-1][-300:] if lines else ""
