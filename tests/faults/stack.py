"""The real stack for fault tests, and an observer that records what the robot side did.

``Stack`` starts ``bioimp router``, ``sim``, ``controller`` and ``supervisor`` as subprocesses
(through the ``procs`` fixture, so they are always stopped) and can kill -9 / restart each.
``Observer`` is a Zenoh session in the test process that records every JointState, every
JointCommand and the 1 Hz statuses, so each figure is measured from the robot side's own
streams: its ``seq`` counts physics ticks (1 ms of simulated time each), its ``effort`` is the
torque it applied.
"""

from __future__ import annotations

import bisect
import os
import signal
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import zenoh

from bioimp.ops.health import http_ok
from bioimp.ops.process import wait_for
from bioimp.runtime import bus
from bioimp.runtime.settings import ServiceSettings
from schemas import keys
from schemas.messages import EStopReport, Gains, JointCommand, JointState, LimitsReport
from schemas.robot import EFFORT_LIMIT, NEUTRAL_POSE
from schemas.status import ControllerStatus, RobotStatus, SupervisorStatus
from tests.support import Proc, on_free_port, wait_until

ROBOT = "baxter-left"
API = "/api/v1"
TOKEN = "fault-tests-write-token-0123456789"
"""An operator's token (gains, limits, presets, e-stop)."""
VIEWER_TOKEN = "fault-tests-viewer-token-0123456789"
ADMIN_TOKEN = "fault-tests-admin-token-0123456789"
TOKEN_LINES = f"fault-tests:{TOKEN}\nwatcher:viewer:{VIEWER_TOKEN}\nkeeper:admin:{ADMIN_TOKEN}\n"


@dataclass(frozen=True, slots=True)
class StateRecord:
    received_ns: int
    seq: int
    sim_time: float
    position: tuple[float, ...]
    effort: tuple[float, ...]


@dataclass(frozen=True, slots=True)
class CommandRecord:
    received_ns: int
    state_seq: int
    effort: tuple[float, ...]


class Observer:
    """Records the robot side's streams from the test process (never drives anything)."""

    def __init__(self, endpoint: str) -> None:
        self.node = bus.Node.open(ServiceSettings(connect=[endpoint]), wait_s=10)
        self.session = self.node.session
        self.rejects = bus.RejectCounter("observer")
        # No lock in the callbacks: list.append is atomic under the GIL, and a garbage
        # collection that runs Zenoh objects' finalizers while a Zenoh callback thread held
        # our lock deadlocked this observer (every callback and the test waiting for 300 s).
        self.states: list[StateRecord] = []
        self.commands: list[CommandRecord] = []
        self.node.subscriber(keys.joint_state(ROBOT), JointState, self._on_state, self.rejects)
        self.node.subscriber(
            keys.joint_command(ROBOT), JointCommand, self._on_command, self.rejects
        )
        status = keys.status
        self.robot_status = self.node.status_log(status(ROBOT, "robot"), RobotStatus, self.rejects)
        self.controller_status = self.node.status_log(
            status(ROBOT, "controller"), ControllerStatus, self.rejects
        )
        self.supervisor_status = self.node.status_log(
            status(ROBOT, "supervisor"), SupervisorStatus, self.rejects
        )

    def _on_state(self, state: JointState, _sample: zenoh.Sample) -> None:
        if state.sim_time is None or abs(time.time_ns() - state.stamp_ns) > 10**9:
            return  # not the simulator's: a fuzzer's well-formed but stale state
        record = StateRecord(
            time.monotonic_ns(),
            state.seq,
            state.sim_time or 0.0,
            tuple(state.position),
            tuple(state.effort),
        )
        self.states.append(record)

    def _on_command(self, command: JointCommand, _sample: zenoh.Sample) -> None:
        self.commands.append(
            CommandRecord(time.monotonic_ns(), command.state_seq, tuple(command.effort))
        )

    # --- reading ------------------------------------------------------------------------

    def states_since(self, since_ns: int) -> list[StateRecord]:
        states = list(self.states)
        index = bisect.bisect_left([s.received_ns for s in states], since_ns)
        return states[index:]

    def commands_since(self, since_ns: int) -> list[CommandRecord]:
        return [c for c in list(self.commands) if c.received_ns >= since_ns]

    def last_state(self) -> StateRecord | None:
        states = self.states
        return states[-1] if states else None

    def latest_robot_status(self) -> RobotStatus | None:
        return self.robot_status.latest

    def latest_controller_status(self) -> ControllerStatus | None:
        return self.controller_status.latest

    def robot_status_since(self, since_ns: int) -> list[RobotStatus]:
        return self.robot_status.since(since_ns)

    def controller_status_since(self, since_ns: int) -> list[ControllerStatus]:
        return self.controller_status.since(since_ns)

    def supervisor_status_since(self, since_ns: int) -> list[SupervisorStatus]:
        return self.supervisor_status.since(since_ns)

    def answering(self, last: int = 20) -> bool:
        """Each of the last ``last`` states received was answered by a command."""
        states = [s.seq for s in self.states[-last:]]
        answered = {c.state_seq for c in self.commands[-3 * last :]}
        return len(states) == last and all(seq in answered for seq in states[:-2])

    def commanding(self, since_ns: int, count: int = 50) -> bool:
        """At least ``count`` commands were seen since ``since_ns`` (monotonic)."""
        return len(self.commands_since(since_ns)) >= count

    def robot_mode_since(self, since_wall_ns: int, mode: str) -> RobotStatus | None:
        for status in self.robot_status_since(since_wall_ns):
            if status.mode == mode:
                return status
        return None

    # --- asking the enforcing processes directly ------------------------------------------

    def controller_gains(self, timeout: float = 1.0) -> Gains | None:
        replies = bus.query(self.session, keys.gains(ROBOT), Gains, timeout=timeout)
        values = [r.value for r in replies if r.value is not None]
        return values[0] if values else None

    def limits(self, timeout: float = 1.0) -> dict[str, Any]:
        replies = bus.query(self.session, keys.limits(ROBOT), LimitsReport, timeout=timeout)
        return {r.value.side: r.value.limits for r in replies if r.value is not None}

    def estops(self, timeout: float = 1.0) -> dict[str, EStopReport]:
        replies = bus.query(self.session, keys.estop(ROBOT), EStopReport, timeout=timeout)
        return {r.value.side: r.value for r in replies if r.value is not None}

    def close(self) -> None:
        self.node.close()


class Gravity:
    """The robot side's gravity channel, recomputed here from the same arm model.

    With it, ``effort - g(q)`` of a JointState is exactly the robot side's command channel
    (the saturated command in torque mode, the hold torque in safe mode).
    """

    def __init__(self, tool: str = "saw") -> None:
        from bioimp.arm import connect, load

        self._client = connect(gui=False)
        self._arm = load(self._client, tool, NEUTRAL_POSE)

    def torques(self, q: tuple[float, ...]) -> np.ndarray:
        return self._arm.gravity_torques(q)

    def close(self) -> None:
        import pybullet as pb

        pb.disconnect(physicsClientId=self._client)


def command_channel(states: list[StateRecord], gravity: Gravity) -> list[tuple[int, np.ndarray]]:
    """(seq, effort - g(q before the step)) for each state whose predecessor is known."""
    out = []
    for before, after in zip(states, states[1:], strict=False):
        if after.seq == before.seq + 1:
            out.append((after.seq, np.asarray(after.effort) - gravity.torques(before.position)))
    return out


def clipped(effort: tuple[float, ...]) -> np.ndarray:
    cap = np.asarray(EFFORT_LIMIT)
    return np.clip(np.asarray(effort), -cap, cap)


@dataclass
class Stack:
    """Router, sim, controller and supervisor as subprocesses, each killable and restartable."""

    start_proc: Callable[..., Proc]
    tmp_path: Path
    port: int = 0
    """The router's; chosen at its first start."""
    http_port: int = 0
    """The supervisor's; chosen at its first start, kept across restarts."""
    procs: dict[str, Proc] = field(default_factory=dict)
    starts: int = 0

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.http_port}{API}"

    @property
    def state_dir(self) -> Path:
        return self.tmp_path / "supervisor-state"

    def _start(
        self, name: str, args: list[str], service: keys.ServiceName | None, timeout: float = 90.0
    ) -> Proc:
        """Start it; ready once ``service``'s liveliness token is declared (the router, which
        has none, once it prints its ready line)."""
        self.starts += 1
        proc = self.start_proc(*args, name=f"{name}-{self.starts}")
        self.procs[name] = proc
        if service is None:
            proc.wait_output("router ready", timeout)
        else:
            with bus.Node.open(ServiceSettings(connect=[self.endpoint]), wait_s=10) as node:
                proc.wait_alive(node.session, keys.health(ROBOT, service), timeout)
        return proc

    def router(self) -> Proc:
        """The router; a restart listens on the same port (the services reconnect to it)."""

        def start(port: int) -> Proc:
            self.port = port
            return self._start("router", ["router", "--listen", self.endpoint], None)

        return start(self.port) if self.port else on_free_port(start)

    def sim(self, *extra: str) -> Proc:
        args = ["sim", "--clock", "realtime", "--scenario", "sawing", "--connect", self.endpoint]
        return self._start("sim", [*args, *extra], "robot")

    def controller(self, *extra: str) -> Proc:
        # Real-time scheduling as deployed: without it, on a loaded 2-core machine the loop
        # starves and the robot side's 20 ms watchdog trips now and then.
        args = ["controller", "--preset", "sawing", "--connect", self.endpoint]
        return self._start("controller", [*args, *extra], "controller")

    @property
    def token_file(self) -> Path:
        return self.tmp_path / "tokens"

    def supervisor(self, *extra: str) -> Proc:
        self.state_dir.mkdir(exist_ok=True)
        token_file = self.token_file
        token_file.write_text(TOKEN_LINES)
        token_file.chmod(0o600)

        def start(port: int) -> Proc:
            self.http_port = port
            args = [
                "supervisor",
                "--port",
                str(port),
                "--state-dir",
                str(self.state_dir),
                "--token-file",
                str(token_file),
                "--connect",
                self.endpoint,
            ]
            proc = self._start("supervisor", [*args, *extra], "supervisor")
            # Its token comes with the app's start-up, before uvicorn listens.
            wait_for(lambda: http_ok(f"{self.url}/healthz", 1.0), 90, "its HTTP API", [proc])
            return proc

        return start(self.http_port) if self.http_port else on_free_port(start)

    def start_all(self, *supervisor_args: str) -> Observer:
        """Router, observer, sim, controller, supervisor; returns once the loop closes."""
        self.router()
        observer = Observer(self.endpoint)
        self.sim()
        self.controller()
        self.supervisor(*supervisor_args)
        wait_loop_closed(observer, time.monotonic_ns(), "start")
        return observer

    def kill(self, name: str) -> int:
        """kill -9 the service's process; returns the monotonic time of the kill, ns."""
        proc = self.procs.pop(name)
        assert proc.alive(), f"{name} died before the kill:\n{proc.output[-3000:]}"
        killed_ns = time.monotonic_ns()
        os.kill(proc.popen.pid, signal.SIGKILL)
        proc.popen.wait(5)
        return killed_ns

    def alive(self, name: str) -> bool:
        return name in self.procs and self.procs[name].alive()

    def assert_alive(self, *names: str) -> None:
        for name in names:
            proc = self.procs[name]
            assert proc.alive(), f"{name} crashed (exit {proc.reap()}):\n{proc.output[-3000:]}"

    def http(self, token: str | None = TOKEN) -> httpx.Client:
        headers = {} if token is None else {"Authorization": f"Bearer {token}"}
        return httpx.Client(base_url=self.url, headers=headers, timeout=10.0)


def wait_loop_closed(observer: Observer, since_ns: int, what: str, timeout: float = 30.0) -> None:
    """Commands flowing (≥ 200 since ``since_ns``) and the robot side in torque mode."""
    wall_since = time.time_ns()
    wait_until(lambda: observer.commanding(since_ns, 200), timeout, f"commands ({what})")
    wait_until(
        lambda: observer.robot_mode_since(wall_since, "torque"),
        timeout,
        f"the robot side in torque mode ({what})",
    )


class ModuleProcs:
    """``procs`` for a module-scoped stack: every process started is stopped by ``close``."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.started: list[Proc] = []

    def __call__(self, *args: str, name: str | None = None) -> Proc:
        proc = Proc(list(args), self.log_dir, name or f"{args[0]}-{len(self.started)}")
        self.started.append(proc)
        return proc

    def close(self) -> None:
        for proc in reversed(self.started):
            proc.stop()


def live_stack(
    tmp_path_factory: pytest.TempPathFactory, *supervisor_args: str
) -> Iterator[tuple[Stack, Observer]]:
    """Start the stack (the supervisor with ``supervisor_args``), yield it, stop it."""
    log_dir: Path = tmp_path_factory.mktemp("live")
    procs = ModuleProcs(log_dir)
    observer: Observer | None = None
    try:
        stack = Stack(procs, log_dir)
        observer = stack.start_all(*supervisor_args)
        yield stack, observer
    finally:
        if observer is not None:
            observer.close()
        procs.close()
