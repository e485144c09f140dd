"""A ROS-side test stack: rosmaster handle, the emulator's events, the gateway seen from Zenoh.

Imported by the gateway tests; the fixtures that start the ROS interpreter and rosmaster are
in conftest.py.
"""

from __future__ import annotations

import contextlib
import json
import xmlrpc.client
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from bioimp.runtime.bus import open_session, subscribe
from bioimp.runtime.rejects import RejectCounter
from bioimp.runtime.settings import ServiceSettings
from schemas import keys
from schemas.messages import EStop, JointState
from schemas.status import RobotStatus
from tests.support import Proc, on_free_port, wait_until

STARTUP_S = 90.0
"""Upper bound for a process to come up. A few seconds normally; on a 2-core machine shared
with other test runs, Python imports alone have taken 20 s."""


@dataclass(frozen=True)
class RosMaster:
    uri: str
    log_dir: Path

    @property
    def env(self) -> dict[str, str]:
        """Environment for a ROS process on loopback talking to this master."""
        return {
            "ROS_MASTER_URI": self.uri,
            "ROS_IP": "127.0.0.1",
            "ROS_HOSTNAME": "127.0.0.1",
            "ROS_LOG_DIR": str(self.log_dir),
        }

    def published_topics(self) -> dict[str, str]:
        code, _, topics = xmlrpc.client.ServerProxy(self.uri).getPublishedTopics("/test", "")
        return dict(topics) if code == 1 else {}


def master_answers(uri: str) -> bool:
    try:
        code, _, _ = xmlrpc.client.ServerProxy(uri).getPid("/test")
    except OSError:
        return False
    return bool(code == 1)


class Events:
    """The emulator's observable events: the JSON lines it prints on stdout."""

    def __init__(self, proc: Proc) -> None:
        self.proc = proc

    def all(self) -> list[dict[str, Any]]:
        out = []
        for line in self.proc.output.splitlines():
            if line.startswith('{"event"'):
                with contextlib.suppress(json.JSONDecodeError):  # a line still being written
                    out.append(json.loads(line))
        return out

    def matching(self, event: str, after: int = 0, **fields: Any) -> list[dict[str, Any]]:
        """Events named ``event`` whose ``fields`` equal the given ones, from index ``after``."""
        return [
            e
            for e in self.all()[after:]
            if e["event"] == event and all(e.get(k) == v for k, v in fields.items())
        ]

    def wait(
        self, event: str, timeout: float = 10.0, after: int = 0, **fields: Any
    ) -> dict[str, Any]:
        found = wait_until(
            lambda: self.matching(event, after, **fields) or not self.proc.alive(),
            timeout,
            f"emulator event {event} {fields}",
        )
        assert isinstance(found, list), f"emulator exited:\n{self.proc.output[-3000:]}"
        return found[0]

    def count(self) -> int:
        return len(self.all())


class Watch:
    """The newest gateway state, status and e-stop seen on Zenoh."""

    def __init__(self, session: zenoh.Session, robot: str = "baxter-left") -> None:
        self.rejects = RejectCounter("test-watch")
        self.state: JointState | None = None
        self.status: RobotStatus | None = None
        self.estops: list[EStop] = []
        self._subscribers = [
            subscribe(session, keys.joint_state(robot), JointState, self._on_state, self.rejects),
            subscribe(
                session, keys.status(robot, "robot"), RobotStatus, self._on_status, self.rejects
            ),
            subscribe(session, keys.estop(robot), EStop, self._on_estop, self.rejects),
        ]

    def _on_state(self, message: JointState, _sample: object) -> None:
        self.state = message

    def _on_status(self, message: RobotStatus, _sample: object) -> None:
        self.status = message

    def _on_estop(self, message: EStop, _sample: object) -> None:
        self.estops.append(message)

    def next_status(self, timeout: float = 15.0) -> RobotStatus:
        """A status published after this call (status goes out once per second)."""
        seen = self.status.seq if self.status is not None else -1
        status = wait_until(
            lambda: self.status if self.status is not None and self.status.seq > seen else None,
            timeout,
            "a fresh gateway status",
        )
        return status

    def close(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()


@dataclass
class Stack:
    """rosmaster + Zenoh router + Baxter emulator + gateway (+ controller), real processes."""

    master: RosMaster
    router: str
    emulator: Proc
    gateway: Proc
    controller: Proc | None
    session: zenoh.Session
    watch: Watch
    """The first robot id's (baxter-left unless told)."""
    first_state: JointState | None = None
    """The first JointState seen once the gateway was up, before any test moved the arm."""
    watches: dict[str, Watch] = field(default_factory=dict)
    """Every robot id the gateway serves (``robots``), the first one ``watch``."""

    @property
    def events(self) -> Events:
        return Events(self.emulator)


def start_stack(
    started: list[Proc],
    ros_python: str,
    master: RosMaster,
    log_dir: Path,
    emulator_args: tuple[str, ...] = (),
    gateway_args: tuple[str, ...] = (),
    controller_args: tuple[str, ...] | None = None,
    robots: tuple[str, ...] = ("baxter-left",),
) -> Stack:
    """Start the processes into ``started``; the caller stops them (``stop_stack``) whatever
    happens, also when this fails half way. ``robots``: the robot ids the gateway serves
    (``gateway_args`` must say so, e.g. --robots), each watched; the first one ``watch``."""

    # The router first, on a port that may have to be picked again; then all the rest at once:
    # each waits for what it needs (router, master), and starting is the slow part.
    def start_router(port: int) -> str:
        endpoint = f"tcp/127.0.0.1:{port}"
        started.append(Proc(["router", "--listen", endpoint], log_dir, "router"))
        started[-1].wait_output("router ready", STARTUP_S)
        return endpoint

    router = on_free_port(start_router)
    emulator = Proc(
        list(emulator_args), log_dir, "emulator", master.env, ros_python,
        "services.baxter_gateway.emulator",
    )  # fmt: skip
    started.append(emulator)
    gateway = Proc(
        ["gateway", "--connect", router, *gateway_args], log_dir, "gateway", master.env, ros_python
    )
    started.append(gateway)
    controller = None
    if controller_args is not None:
        controller = Proc(
            ["controller", "--connect", router, *controller_args], log_dir, "controller"
        )
        started.append(controller)
    session = open_session(ServiceSettings(connect=[router]), wait_s=10)
    watches = {robot: Watch(session, robot) for robot in robots}
    stack = Stack(
        master, router, emulator, gateway, controller, session, watches[robots[0]], None, watches
    )
    try:
        Events(emulator).wait("ready", timeout=STARTUP_S)
        wait_until(
            lambda: (
                all(
                    (s := w.status) is not None and s.robot_enabled and s.ros_connected
                    for w in watches.values()
                )
                or not gateway.alive()
            ),
            STARTUP_S,
            "the gateway to report Baxter enabled",
        )
        assert gateway.alive(), gateway.output[-3000:]
        for watch in watches.values():
            wait_until(lambda w=watch: w.state, STARTUP_S, "a JointState")
        stack.first_state = stack.watch.state
    except BaseException:
        stop_stack([], stack)
        raise
    return stack


@contextlib.contextmanager
def module_stack(
    ros_python: str, master: RosMaster, log_dir: Path, **options: Any
) -> Iterator[Stack]:
    """A stack for a module's fixture (``start_stack``'s options), stopped after it, with the
    gateway a test may have started in its place."""
    started: list[Proc] = []
    running = None
    try:
        running = start_stack(started, ros_python, master, log_dir, **options)
        yield running
    finally:
        stop_stack([*started, running.gateway] if running else started, running)


def stop_stack(started: list[Proc], stack: Stack | None) -> None:
    if stack is not None:
        for watch in stack.watches.values():
            watch.close()
        stack.session.close()
    for proc in reversed(started):
        proc.stop()
