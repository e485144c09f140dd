"""The process supervisor: restart with backoff, ordered shutdown, nothing left behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from bioimp.ops.launcher import Backoff, Launcher, Service
from bioimp.ops.process import port_taken
from bioimp.runtime.bus import open_session
from bioimp.runtime.settings import ServiceSettings
from tests.support import REPO, PortTaken, free_port, gone, on_free_port, wait_until

# A child that reports its pid, leaves a grandchild in its process group, writes its name to
# ORDER when SIGTERM arrives (or ignores SIGTERM when told to), and then exits.
CHILD = r"""
import os, signal, subprocess, sys, time
name, order, stubborn = sys.argv[1], sys.argv[2], sys.argv[3] == "stubborn"
grandchild = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
def on_term(signum, frame):
    if stubborn:
        return
    with open(order, "a") as f:
        f.write(name + "\n")
    grandchild.terminate()
    sys.exit(0)
signal.signal(signal.SIGTERM, on_term)
print(f"ready {os.getpid()} {grandchild.pid}", flush=True)
while True:
    time.sleep(1)
"""


class Running:
    """A launcher supervising on a thread of its own (which lives until it has stopped all)."""

    def __init__(self, launcher: Launcher) -> None:
        self.launcher = launcher
        self.stop = threading.Event()
        self.lines: list[str] = []
        launcher.say = self.lines.append
        self.code: int | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        self.code = self.launcher.run(self.stop)

    def said(self, text: str) -> bool:
        return any(text in line for line in list(self.lines))

    def finish(self) -> int | None:
        self.stop.set()
        self.thread.join(10)
        assert not self.thread.is_alive(), "launcher did not stop"
        return self.code


@pytest.fixture
def running(tmp_path: Path) -> Iterator[list[Running]]:
    started: list[Running] = []
    yield started
    for run in started:
        run.finish()


def child(name: str, order: Path, stage: int, stubborn: bool = False) -> Service:
    argv = [sys.executable, "-c", CHILD, name, str(order), "stubborn" if stubborn else "polite"]
    return Service(name, argv, stage=stage)


def ready_pids(launcher: Launcher, service: Service) -> tuple[int, int]:
    def ready() -> tuple[int, int] | None:
        path = launcher.log_path(service)
        for line in path.read_text().splitlines() if path.exists() else []:
            if line.startswith("ready "):
                pid, grandchild = line.split()[1:]
                return int(pid), int(grandchild)
        return None

    return wait_until(ready, 60, f"{service.name} to be ready")


def test_a_killed_service_is_restarted_with_backoff(tmp_path: Path, running: list[Running]) -> None:
    def start(port: int) -> tuple[str, Launcher, Running]:
        endpoint = f"tcp/127.0.0.1:{port}"
        argv = [sys.executable, "-m", "bioimp.cli", "router", "--listen", endpoint]
        backoff = Backoff(initial_s=0.1, max_s=0.4)
        launcher = Launcher([Service("router", argv)], log_dir=tmp_path / "logs", backoff=backoff)
        run = Running(launcher)
        running.append(run)
        log = launcher.log_path(launcher.services[0])

        def said() -> str:
            return log.read_text(errors="replace") if log.exists() else ""

        wait_until(lambda: "router ready" in said() or port_taken(said()), 60, "router ready")
        if "router ready" not in said():
            run.finish()
            raise PortTaken(said()[-1500:])
        return endpoint, launcher, run

    endpoint, launcher, run = on_free_port(start)
    first = wait_until(lambda: launcher.pids().get("router"), 10, "router started")

    os.kill(first, signal.SIGKILL)

    wait_until(lambda: run.said("router: restarted"), 60, "the restart")
    assert run.said("router: exited (killed by SIGKILL)"), run.lines
    assert run.said("restarting in 0.1 s (crash 1 in a row)"), run.lines
    second = launcher.pids()["router"]
    assert second != first
    with open_session(ServiceSettings(connect=[endpoint]), wait_s=60) as session:
        assert session.zid()  # the restarted router accepts sessions again
    assert run.finish() == 0
    wait_until(lambda: gone(second), 5, "the router gone")


def test_backoff_doubles_up_to_its_cap_and_starts_over_after_a_stable_run() -> None:
    backoff = Backoff(initial_s=0.5, max_s=8.0, stable_s=10.0)
    assert [backoff.delay(n) for n in range(1, 7)] == [0.5, 1.0, 2.0, 4.0, 8.0, 8.0]
    assert backoff.crashes_in_a_row(4, ran_s=9.99) == 5  # a crash loop goes on
    assert backoff.crashes_in_a_row(4, ran_s=10.0) == 1  # a stable run starts it over
    assert backoff.delay(backoff.crashes_in_a_row(4, ran_s=3600.0)) == 0.5


@pytest.mark.parametrize(("stable_s", "counts"), [(3600.0, [1, 2, 3]), (0.0, [1, 1, 1])])
def test_the_launcher_counts_crashes_in_a_row_unless_the_run_was_stable(
    tmp_path: Path, running: list[Running], stable_s: float, counts: list[int]
) -> None:
    # A service that exits at once: every run is shorter than an hour and at least 0 s long,
    # so stable_s decides the count without depending on how fast the machine is.
    crasher = Service("crasher", ["sh", "-c", "exit 3"])
    backoff = Backoff(initial_s=0.01, max_s=0.02, stable_s=stable_s)
    run = Running(Launcher([crasher], log_dir=tmp_path / "logs", backoff=backoff))
    running.append(run)

    wait_until(lambda: crasher.starts >= 4, 30, "three restarts")
    run.finish()

    said = [line.split("(crash ")[1] for line in run.lines if "(crash " in line][:3]
    assert said == [f"{n} in a row)" for n in counts], run.lines


def test_shutdown_is_ordered_by_stage_and_kills_stragglers_with_their_groups(
    tmp_path: Path, running: list[Running]
) -> None:
    order = tmp_path / "order"
    services = [
        child("router", order, stage=4),
        child("controller", order, stage=1),
        child("stubborn", order, stage=2, stubborn=True),
        child("robot", order, stage=0),
        child("supervisor", order, stage=2),
    ]
    launcher = Launcher(services, log_dir=tmp_path / "logs", shutdown_budget_s=2.0)
    run = Running(launcher)
    running.append(run)
    pids = [pid for service in services for pid in ready_pids(launcher, service)]

    assert run.finish() == 0

    assert order.read_text().split() == ["robot", "controller", "supervisor", "router"]
    assert run.said("stubborn: did not stop in time; killing it"), run.lines
    wait_until(lambda: all(gone(pid) for pid in pids), 5, "every child and grandchild gone")


def test_a_usage_error_is_not_restarted_and_stops_the_stack(
    tmp_path: Path, running: list[Running]
) -> None:
    order = tmp_path / "order"
    robot_log = tmp_path / "logs" / "robot.log"
    # The bad command line runs once the robot is ready, so the robot's SIGTERM handler is set.
    bad_router = (
        'until grep -q ready "$0"; do sleep 0.05; done; '
        f"exec {sys.executable} -m bioimp.cli router --log-level loud"
    )
    bad = Service("router", ["sh", "-c", bad_router, str(robot_log)], stage=4)
    launcher = Launcher([child("robot", order, stage=0), bad], log_dir=tmp_path / "logs")
    run = Running(launcher)
    running.append(run)
    robot_pid, grandchild = ready_pids(launcher, launcher.services[0])

    run.thread.join(120)

    assert run.code == 2
    assert run.said("router: exited (exit code 2)"), run.lines
    assert run.said("not restarting"), run.lines
    assert order.read_text().split() == ["robot"]
    wait_until(lambda: gone(robot_pid) and gone(grandchild), 5, "the robot and its grandchild gone")


LAUNCHER_ALONE = r"""
import sys, threading
from pathlib import Path
from bioimp.ops.launcher import Launcher, Service
argv = [sys.executable, "-m", "bioimp.cli", "router", "--listen", sys.argv[1]]
Launcher([Service("router", argv)], log_dir=Path(sys.argv[2])).run(threading.Event())
"""


def test_services_do_not_outlive_a_killed_launcher(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with (tmp_path / "launcher.log").open("wb") as log:
        parent = subprocess.Popen(
            [sys.executable, "-c", LAUNCHER_ALONE, endpoint, str(tmp_path)],
            stdout=log,
            stderr=subprocess.STDOUT,
            cwd=REPO,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
    try:
        wait_until(lambda: "router: started" in (tmp_path / "launcher.log").read_text(), 60)
        pid = int((tmp_path / "launcher.log").read_text().split("(pid ")[1].split(")")[0])
        parent.kill()  # SIGKILL: the launcher cannot stop anything itself
        parent.wait(5)
        wait_until(lambda: gone(pid), 30, "the router to follow its launcher")
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait(5)


def test_a_program_that_cannot_start_stops_the_stack(tmp_path: Path) -> None:
    lines: list[str] = []
    ghost = Service("ghost", [str(tmp_path / "no-such-program")])
    launcher = Launcher([ghost], log_dir=tmp_path / "logs", say=lines.append)
    assert launcher.run(threading.Event()) == 1
    assert any("ghost: cannot start" in line for line in lines), lines
