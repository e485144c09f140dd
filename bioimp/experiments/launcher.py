"""Run the real distributed stack for one experiment: router, recorder, controller, sim.

Each is its own ``bioimp`` process on a private router (a free loopback port, so an
experiment never talks to a stack that happens to run on this machine), started in the order
that loses nothing: the recorder's subscription is routed before anything publishes, the
controller answers the gains queryable before the sim's first state, and the sim runs in
lockstep until its ``--duration``. Then the controller stops, the recorder writes what it
still holds and closes the file, and the router goes last.
"""

from __future__ import annotations

import contextlib
import logging
import os
import resource
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import zenoh
from pydantic import BaseModel

from bioimp.ops.launcher import DIRECT_LINK, ChildSetup, pair_placement
from bioimp.runtime.bus import alive, open_session, query, subscribe
from bioimp.runtime.rejects import RejectCounter
from bioimp.runtime.settings import ServiceSettings
from schemas import keys
from schemas.messages import Ack, Gains, SafetyLimits
from schemas.status import RecorderStatus, RobotStatus

log = logging.getLogger("bioimp.experiment")

STARTUP_TIMEOUT_S = 60.0
"""Router, recorder, controller each up and visible within this (pybullet and imports are slow
on a loaded 2-core machine; a healthy start takes 1-3 s)."""
STOP_TIMEOUT_S = 10.0
"""SIGTERM, then SIGKILL after this; services stop within 1 s by contract."""
RECORDER_CLOSE_TIMEOUT_S = 120.0
"""The recorder drains its queue before closing: generous, a backlog is written, not lost."""
ROUTER_CONFIG = """{
  // The experiment's private router (and its peers' transport settings). In lockstep one state is in flight at a time, so a
  // router that waits for a starved subscriber (the recorder on a loaded machine) costs
  // nothing, while Zenoh's default (drop a DROP-congestion sample after 1 ms with 2 batches
  // queued) loses samples from the recording. Everything else is Zenoh's default.
  scouting: { multicast: { enabled: false } },
  transport: { link: { tx: { queue: {
    size: { real_time: 16, data: 16, data_low: 4 },
    congestion_control: { drop: { wait_before_drop: 100000 } },
  } } } },
}
"""
LOCKSTEP_STATE_TIMEOUT_S = 1.0
"""The controller's state_timeout_s for the run (the contract's maximum; default 0.05 s).
In lockstep simulated time stands still while the controller thinks, so a state's wall-clock
age says nothing about the arm; on a loaded machine the 0.05 s default would make the
controller skip states and the run depend on the machine's load instead of the seed."""
LOCKSTEP_COMMAND_WAIT_S = 3.0
"""The sim's --lockstep-timeout (default 0.25 s), above LOCKSTEP_STATE_TIMEOUT_S for the
same reason: a slow answer delays the run instead of becoming a missed command."""


class StackError(RuntimeError):
    """A process of the stack failed to start or died: the run is not an experiment."""


def free_port() -> int:
    """A loopback port free now. Another process may take it before the child listens on it:
    start the child with ``port_taken`` in mind (pick another port and start it again)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


PORT_ATTEMPTS = 5


def port_taken(output: str) -> bool:
    """Whether a child's output says it could not listen because the port was taken.

    Zenoh and uvicorn report the bind failure only as text; both quote the OS's EADDRINUSE
    message, which is what this looks for.
    """
    return "address already in use" in output.lower()


def _cpu_list(cpus: frozenset[int] | None) -> str:
    return "any CPU" if cpus is None else "CPU " + ",".join(map(str, sorted(cpus)))


def chain_setup() -> ChildSetup:
    """The pre-exec setup of a lockstep-chain process, placed as ``run_stack`` places it
    (for processes started by other launchers, e.g. the benchmarks').

    The chain also runs SCHED_BATCH: a woken thread then waits for the running one to block
    instead of preempting it, so a hand-off is one context switch, not three (the woken
    thread would preempt the waker only to wait for the GIL it holds); ~15 % more steps/s on
    this VM."""
    return ChildSetup(pair_placement()[0], batch=True)


class Process:
    """One ``bioimp`` subprocess in its own process group, output to ``log_dir/<name>.log``."""

    def __init__(
        self,
        name: str,
        args: Sequence[str],
        log_dir: Path,
        cpus: frozenset[int] | None = None,
        batch: bool = False,
    ) -> None:
        self.name = name
        self.args = list(args)
        self.cpus = cpus
        """The CPUs it (every thread of it) runs on; None: wherever the OS puts it."""
        self.log_path = log_dir / f"{name}.log"
        self._log: IO[bytes] = self.log_path.open("wb")
        self.popen = subprocess.Popen(
            [sys.executable, "-m", "bioimp.cli", *args],
            stdout=self._log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
            start_new_session=True,  # Ctrl-C reaches the experiment only; it stops us in order
            preexec_fn=ChildSetup(cpus, batch),
        )
        self.started = time.monotonic()
        self.cpu_s: float | None = None
        """CPU seconds (user + system) the process used, known once it is reaped."""

    def _reap(self, wait: float | None) -> int | None:
        """poll/wait; the process's CPU time is the children's-usage delta across the reap."""
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        code = self.popen.poll() if wait is None else self.popen.wait(wait)
        if code is not None and self.cpu_s is None:
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            self.cpu_s = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        return code

    def alive(self) -> bool:
        return self._reap(None) is None

    def output(self) -> str:
        if not self._log.closed:  # stop() closes it; its output stays readable from the file
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def tail(self, lines: int = 25) -> str:
        return "\n".join(self.output().splitlines()[-lines:])

    def stop(self, timeout: float = STOP_TIMEOUT_S) -> int:
        if self.alive():
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.popen.pid, signal.SIGTERM)
            try:
                self._reap(timeout)
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop within %.0f s: killing it", self.name, timeout)
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.popen.pid, signal.SIGKILL)
                self._reap(5)
        self._log.close()
        return int(self.popen.returncode)


@dataclass
class StackRun:
    mcap: Path
    wall_s: float
    """From the sim's start to its exit, s."""
    exit_codes: dict[str, int] = field(default_factory=dict)
    gains_ack: Ack | None = None
    cpu_s: dict[str, float] = field(default_factory=dict)
    """CPU seconds each process used over its whole life (start-up included)."""
    cpus: dict[str, list[int]] = field(default_factory=dict)
    """The CPUs each pinned process ran on (empty: none pinned, see bioimp.ops.launcher.pair_placement)."""


@dataclass(frozen=True)
class StackConfig:
    scenario: str
    seed: int
    duration: float
    preset: str
    mcap: Path
    log_dir: Path
    gains: Gains | None = None
    """Applied through the gains queryable before the sim starts (None: the preset as is)."""
    robot: str = keys.DEFAULT_ROBOT
    rate_hz: float = 1000.0
    """Control rate of sim and controller (the paper's is 1000)."""
    effects: str = "none"
    """The sim's non-ideal arm and partner (``bioimp sim --effects``; none: the ideal ones)."""


Progress = Callable[[float, float], None]
"""Called with (simulated seconds done, simulated seconds planned)."""


def _wait(
    what: str,
    condition: Callable[[], object],
    procs: Sequence[Process],
    stop: threading.Event,
    timeout: float = STARTUP_TIMEOUT_S,
) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        for proc in procs:
            if not proc.alive():
                raise StackError(
                    f"{proc.name} exited ({proc.popen.returncode}) while waiting for "
                    f"{what}:\n{proc.tail()}"
                )
        if stop.is_set():
            raise KeyboardInterrupt
        if time.monotonic() > deadline:
            raise StackError(f"timed out after {timeout:.0f} s waiting for {what}")
        stop.wait(0.05)


def run_stack(
    config: StackConfig, stop: threading.Event, progress: Progress | None = None
) -> StackRun:
    """Run the stack once; raises StackError if any part fails, KeyboardInterrupt on ``stop``."""
    config.log_dir.mkdir(parents=True, exist_ok=True)
    started: list[Process] = []
    chain_cpus, other_cpus = pair_placement()
    if chain_cpus is not None:
        log.info(
            "CPUs: sim and controller on %s (SCHED_BATCH), router and recorder on %s",
            _cpu_list(chain_cpus),
            _cpu_list(other_cpus),
        )

    def start(name: str, *args: str, chain: bool = False) -> Process:
        proc = Process(name, args, config.log_dir, chain_cpus if chain else other_cpus, chain)
        started.append(proc)
        return proc

    exit_codes: dict[str, int] = {}
    try:
        router_config = config.log_dir / "router.json5"
        router_config.write_text(ROUTER_CONFIG)
        direct = (*DIRECT_LINK, "--zenoh-config", str(router_config))
        endpoint, router = _start_router(start, router_config, stop)
        connect = ["--connect", endpoint, "--robot", config.robot]
        with open_session(ServiceSettings(connect=[endpoint]), stop=stop, wait_s=10) as session:
            recorder_status: list[RecorderStatus] = []
            robot_status: list[RobotStatus] = []
            rejects = RejectCounter("experiment")
            subs = [
                subscribe(
                    session,
                    keys.status(config.robot, "recorder"),
                    RecorderStatus,
                    lambda m, _s: recorder_status.append(m),
                    rejects,
                ),
                subscribe(
                    session,
                    keys.status(config.robot, "robot"),
                    RobotStatus,
                    lambda m, _s: robot_status.append(m),
                    rejects,
                ),
            ]

            def token(service: keys.ServiceName) -> Callable[[], bool]:
                return lambda: bool(alive(session, keys.health(config.robot, service), 0.5))

            recorder = start(
                "recorder",
                "record",
                "--out",
                str(config.mcap),
                *connect,
                *direct,
            )
            _wait("the recorder's subscription", token("recorder"), started, stop)
            controller = start(
                "controller",
                "controller",
                "--preset",
                config.preset,
                "--rate",
                f"{config.rate_hz:g}",
                "--no-realtime",
                *connect,
                *direct,
                chain=True,
            )
            _wait("the controller", token("controller"), started, stop)
            limits = SafetyLimits(state_timeout_s=LOCKSTEP_STATE_TIMEOUT_S, revision=1)
            _set(session, keys.limits(config.robot), limits, "limits", started, stop)
            ack = None
            if config.gains is not None:
                # immediate: the run starts from these gains, not from a filter towards them
                gains = config.gains.model_copy(update={"immediate": True})
                ack = _set(session, keys.gains(config.robot), gains, "gains", started, stop)

            sim = start(
                "sim",
                "sim",
                "--clock",
                "lockstep",
                "--scenario",
                config.scenario,
                "--duration",
                f"{config.duration:g}",
                "--seed",
                str(config.seed),
                "--rate",
                f"{config.rate_hz:g}",
                "--lockstep-timeout",
                f"{LOCKSTEP_COMMAND_WAIT_S:g}",
                "--effects",
                config.effects,
                *connect,
                *direct,
                chain=True,
            )
            sim_start = time.monotonic()
            others = [p for p in started if p is not sim]
            while sim.alive():
                _check_alive(others)
                if stop.is_set():
                    raise KeyboardInterrupt
                if progress is not None and robot_status and robot_status[-1].sim_time is not None:
                    progress(min(robot_status[-1].sim_time, config.duration), config.duration)
                stop.wait(0.1)
            wall = time.monotonic() - sim_start
            exit_codes["sim"] = sim.stop()
            if exit_codes["sim"] != 0:
                raise StackError(f"the sim exited with {exit_codes['sim']}:\n{sim.tail()}")
            if progress is not None:
                progress(config.duration, config.duration)
            exit_codes["controller"] = controller.stop()
            quiet_since = time.time_ns()

            # Everything the sim and controller sent has left them before they exited; a
            # recorder status stamped after that with an empty queue has it all in its writer.
            def caught_up() -> bool:
                last = recorder_status[-1] if recorder_status else None
                return last is not None and last.stamp_ns > quiet_since and last.queue_depth == 0

            _wait(
                "the recorder to catch up",
                caught_up,
                [recorder, router],
                stop,
                timeout=RECORDER_CLOSE_TIMEOUT_S,
            )
            for sub in subs:
                sub.undeclare()
        exit_codes["recorder"] = recorder.stop(RECORDER_CLOSE_TIMEOUT_S)
        exit_codes["router"] = router.stop()
        if exit_codes["recorder"] != 0:
            raise StackError(
                f"the recorder exited with {exit_codes['recorder']}:\n{recorder.tail()}"
            )
        cpu = {p.name: round(p.cpu_s, 2) for p in started if p.cpu_s is not None}
        cpus = {p.name: sorted(p.cpus) for p in started if p.cpus is not None}
        return StackRun(config.mcap, wall, exit_codes, ack, cpu, cpus)
    finally:
        for proc in reversed(started):  # robot side first: never a commanded arm without a sim
            if proc.alive():
                proc.stop(RECORDER_CLOSE_TIMEOUT_S if proc.name == "recorder" else STOP_TIMEOUT_S)


def _start_router(
    start: Callable[..., Process], config: Path, stop: threading.Event
) -> tuple[str, Process]:
    """The run's private router on a free port (another one if that was taken meanwhile)."""
    for attempt in range(1, PORT_ATTEMPTS + 1):
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        router = start("router", "router", "--listen", endpoint, "--zenoh-config", str(config))

        def ready(router: Process = router) -> bool:
            return "router ready" in router.output()

        try:
            _wait("the router", ready, [router], stop)
            return endpoint, router
        except StackError:
            if attempt == PORT_ATTEMPTS or not port_taken(router.output()):
                raise
            router.stop()
    raise AssertionError("unreachable")


def _check_alive(procs: Sequence[Process]) -> None:
    for proc in procs:
        if not proc.alive():
            raise StackError(
                f"{proc.name} died ({proc.popen.returncode}) during the run:\n{proc.tail()}"
            )


def _set(
    session: zenoh.Session,
    key: str,
    value: BaseModel,
    what: str,
    procs: Sequence[Process],
    stop: threading.Event,
) -> Ack:
    """Set ``value`` through the contract's queryable, the way an operator would."""
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    while True:
        for reply in query(session, key, Ack, value, timeout=2.0):
            if reply.value is not None:
                return reply.value
            if reply.error is not None and reply.error.error != "refused":
                raise StackError(f"the controller refused the {what}: {reply.error.detail}")
        _check_alive(procs)
        if stop.is_set():
            raise KeyboardInterrupt
        if time.monotonic() > deadline:
            raise StackError(f"no controller answered the {what} set")
