"""kill -9 the Zenoh router mid-run, restart it on the same endpoint: the loop closes again.

While the router is gone nothing crosses the bus, so the robot side's watchdog must hold the
arm (safe mode); after the restart every service reconnects on its own (the bus helper's
connect/retry: 100 ms doubling to 500 ms) and the controller commands again.

How fast they reconnect is printed, not asserted (a test asserts behaviour, not speed); no
benchmark in bench/ measures it yet.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from bioimp.runtime import bus
from tests.faults.stack import ROBOT, Observer, Stack, wait_loop_closed
from tests.support import Proc, wait_until

RECONNECT_WAIT_S = 15.0
"""Bound on each wait after the restart (the reconnect normally takes well under a second)."""
OUTAGE_S = 1.0
"""How long the router stays dead: 50 times the robot side's command timeout."""
HELD_MAX_RAD = 0.2
"""The safe-mode hold is a stiff spring (docs/robot_sim.md), not a brake: against the sawing
partner's pull it gives ~0.1 rad; an arm left unheld would drop far more in the outage."""


def test_router_killed_and_restarted_services_reconnect_and_the_loop_closes(
    procs: Callable[..., Proc], tmp_path: Path
) -> None:
    stack = Stack(procs, tmp_path)
    stack.router()
    observer = Observer(stack.endpoint)
    try:
        stack.sim()
        stack.controller()
        stack.supervisor()
        wait_loop_closed(observer, time.monotonic_ns(), "start")
        wait_until(observer.answering, 10, "the loop answering every state")
        before = observer.latest_robot_status()
        assert before is not None
        last_before = observer.last_state()
        assert last_before is not None

        killed_ns = stack.kill("router")
        # The one place this test lets time pass: the outage is the fault being injected.
        threading.Event().wait(OUTAGE_S)
        for name in ("sim", "controller", "supervisor"):
            stack.assert_alive(name)

        stack.router()
        ready_ns = time.monotonic_ns()
        wall = time.time_ns()
        health = f"bioimp/{ROBOT}/health/*"

        def all_back() -> list[str] | None:
            tokens = bus.alive(observer.session, health, timeout=0.2)
            return tokens if len(tokens) >= 3 else None

        tokens = wait_until(
            all_back, RECONNECT_WAIT_S, "every service's liveliness token after the restart"
        )
        tokens_s = (time.monotonic_ns() - ready_ns) / 1e9
        wait_until(
            lambda: observer.commanding(ready_ns, 200),
            RECONNECT_WAIT_S,
            "commands after the restart",
        )
        commands_s = (time.monotonic_ns() - ready_ns) / 1e9
        robot = wait_until(
            lambda: observer.robot_mode_since(wall, "torque"),
            RECONNECT_WAIT_S,
            "robot side in torque mode",
        )
        outage = (ready_ns - killed_ns) / 1e9
        assert robot.watchdog_trips > before.watchdog_trips, (
            f"no watchdog trip over a {outage:.1f} s outage: {before.watchdog_trips} -> "
            f"{robot.watchdog_trips}"
        )
        first_after = observer.states_since(ready_ns)[0]
        excursion = np.abs(np.subtract(first_after.position, last_before.position))
        assert excursion.max() <= HELD_MAX_RAD, (
            f"arm moved {np.round(excursion, 4).tolist()} rad across the "
            f"{first_after.seq - last_before.seq}-tick outage (limit {HELD_MAX_RAD})"
        )
        assert "controller" in str(tokens) and "robot" in str(tokens), tokens
        wait_loop_closed(observer, time.monotonic_ns(), "after the restart")
        stack.assert_alive("router", "sim", "controller", "supervisor")
        print(
            f"\nrouter kill -9 + restart after {outage:.1f} s: tokens back in {tokens_s:.2f} s, "
            f"commands in {commands_s:.2f} s; watchdog trips {before.watchdog_trips} -> "
            f"{robot.watchdog_trips}; arm moved {excursion.max():.4f} rad over "
            f"{first_after.seq - last_before.seq} ticks"
        )
    finally:
        observer.close()
