"""kill -9 each service of a realtime sawing run and check the others keep the arm safe.

Every figure is measured from the robot side's own streams (JointState seq = physics tick,
1 ms of simulated time; effort = applied torque), recorded by an observer session.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from schemas.messages import SafetyLimits
from schemas.presets import preset
from tests.faults.stack import (
    Gravity,
    Observer,
    Stack,
    StateRecord,
    command_channel,
    wait_loop_closed,
)
from tests.support import Proc, wait_until

LIMITS = SafetyLimits()
TIMEOUT_TICKS = round(LIMITS.command_timeout_s / 0.001)
EXCURSION_MAX_RAD = 0.05


@pytest.fixture
def stack(procs: Callable[..., Proc], tmp_path: Path) -> Iterator[Stack]:
    yield Stack(procs, tmp_path)


@pytest.fixture
def gravity() -> Iterator[Gravity]:
    model = Gravity("saw")
    yield model
    model.close()


def safe_mode_entry(states: list[StateRecord], gravity: Gravity) -> tuple[int, int]:
    """(first tick of the last torque hold, first tick of safe mode after it).

    After the last command it applied, the robot side holds that command's torque (torque
    mode) until its watchdog trips into the damped posture hold. Its command channel
    ``effort - g(q)`` is therefore exactly constant from the tick that command was applied
    until the tick safe mode starts; with fresh commands, or in the posture hold, it changes
    every tick. The last such constant run in the record is the watchdog's countdown.
    """
    channel = command_channel(states, gravity)
    runs: list[tuple[int, int]] = []  # (index of the first tick, index of the last tick)
    start = 0
    for i in range(1, len(channel) + 1):
        if i < len(channel) and np.allclose(channel[i][1], channel[i - 1][1], rtol=0, atol=1e-7):
            continue
        if i - start >= 3:
            runs.append((start, i - 1))
        start = i
    assert runs, f"no torque hold in the {len(channel)} ticks around the kill"
    first, last = runs[-1]
    assert last + 1 < len(channel), "still holding a command at the end of the record"
    return channel[first][0], channel[last + 1][0]


def test_controller_killed_robot_holds_then_resumes_with_restored_gains(
    stack: Stack, gravity: Gravity
) -> None:
    observer = stack.start_all()
    try:
        tuned = preset("sawing").model_copy(update={"a": 0.5, "k_max": [90.0] * 7})
        with stack.http() as api:
            reply = api.put("/robots/baxter-left/gains", json=tuned.model_dump(mode="json"))
            assert reply.status_code == 200, reply.text
            revision = reply.json()["revision"]
        # Run with the tuned gains for a while (1000 ticks = 1 s of sawing).
        settled = observer.last_state()
        assert settled is not None
        wait_until(
            lambda: (s := observer.last_state()) is not None and s.seq > settled.seq + 1000,
            20,
            "1000 more ticks",
        )
        trips_before = observer.latest_robot_status()
        assert trips_before is not None
        wait_until(observer.answering, 10, "the loop answering every state (to kill it then)")
        killed_ns = stack.kill("controller")
        at_kill = observer.states_since(0)
        at_kill = [s for s in at_kill if s.received_ns <= killed_ns]
        kill_state = at_kill[-1]
        wall_after_kill = time.time_ns()
        safe = wait_until(
            lambda: observer.robot_mode_since(wall_after_kill, "safe"),
            10,
            "the robot side's status to report safe mode",
        )
        wait_until(
            lambda: (s := observer.last_state()) is not None and s.seq > kill_state.seq + 1500,
            20,
            "1.5 s of ticks after the kill",
        )
        after = [kill_state, *observer.states_since(killed_ns + 1)]
        # From 300 ticks before the kill: on a loaded machine the watchdog may have tripped
        # just before it; the figure is then measured from the last command applied.
        around = [s for s in at_kill[-300:] if s.seq < kill_state.seq] + after[:1500]
        hold_from, safe_at = safe_mode_entry(around, gravity)
        ticks_to_safe = safe_at - hold_from
        assert ticks_to_safe <= TIMEOUT_TICKS + 2, (
            f"safe mode {ticks_to_safe} ticks after the last command applied (tick {hold_from} "
            f"to {safe_at}); limit command_timeout_s {TIMEOUT_TICKS} + 2 ticks"
        )
        assert safe.watchdog_trips > trips_before.watchdog_trips, (
            f"watchdog trips {trips_before.watchdog_trips} -> {safe.watchdog_trips}"
        )
        positions = np.array([s.position for s in after])
        excursion = np.abs(positions - positions[0]).max(axis=0)
        assert excursion.max() <= EXCURSION_MAX_RAD, (
            f"excursion since the kill over {len(after)} ticks: {np.round(excursion, 4)} rad "
            f"per joint, max {excursion.max():.4f} > {EXCURSION_MAX_RAD}"
        )
        print(
            f"\ncontroller kill: safe mode {ticks_to_safe} ticks after the last applied "
            f"command (limit {TIMEOUT_TICKS}+2); kill at tick {kill_state.seq}, hold from "
            f"{hold_from}, safe at {safe_at}; max excursion {excursion.max():.4f} rad "
            f"(per joint {np.round(excursion, 4).tolist()}) over {len(after)} ticks"
        )

        # Restart: commands resume and the supervisor restores the tuned gains.
        restarted_ns = time.monotonic_ns()
        stack.controller()
        wait_loop_closed(observer, restarted_ns, "after the controller restart")

        def restored() -> bool:
            gains = observer.controller_gains()
            skip = {"revision", "expected_revision"}
            return gains is not None and gains.model_dump(exclude=skip) == tuned.model_dump(
                exclude=skip
            )

        wait_until(restored, 15, "the supervisor to restore the tuned gains")
        restored_s = (time.monotonic_ns() - restarted_ns) / 1e9
        print(
            f"controller restart: loop closed and gains (revision {revision}) restored "
            f"{restored_s:.2f} s after the restart began"
        )
        stack.assert_alive("router", "sim", "supervisor", "controller")
    finally:
        observer.close()


def test_estop_while_the_controller_is_unreachable_still_engages_the_robot_side(
    stack: Stack,
) -> None:
    observer = stack.start_all()
    try:
        stack.kill("controller")
        wall = time.time_ns()
        wait_until(lambda: observer.robot_mode_since(wall, "safe"), 10, "safe mode after kill")
        with stack.http() as api:
            reply = api.post("/robots/baxter-left/estop", json={"reason": "fault test"})
            assert reply.status_code == 200, reply.text
        estops = wait_until(
            lambda: (e := observer.estops()).get("robot") and e["robot"].engaged and e,
            5,
            "the robot side to report the e-stop engaged",
        )
        assert "controller" not in estops, f"a dead controller answered: {estops}"
        wall = time.time_ns()
        status = wait_until(
            lambda: observer.robot_mode_since(wall, "estop"), 5, "robot status mode estop"
        )
        assert status.estop_engaged, status
        # The restarted controller starts latched and commands nothing through the e-stop.
        restarted = time.monotonic_ns()
        stack.controller()
        wait_until(
            lambda: (e := observer.estops()).get("controller") and e["controller"].engaged,
            5,
            "the restarted controller to report the e-stop latched",
        )
        wait_until(
            lambda: (
                (s := observer.latest_controller_status()) is not None
                and s.stamp_ns > wall
                and s.estop_engaged
            ),
            5,
            "controller status with the e-stop",
        )
        assert observer.commands_since(restarted) == [], "commands through a latched e-stop"
        stack.assert_alive("router", "sim", "supervisor", "controller")
    finally:
        observer.close()


def ticks_later(observer: Observer, ticks: int, what: str) -> StateRecord:
    start = observer.last_state()
    assert start is not None
    return wait_until(
        lambda: (s := observer.last_state()) is not None and s.seq >= start.seq + ticks and s,
        30,
        what,
    )


def test_robot_side_killed_controller_stops_then_resumes_by_itself(stack: Stack) -> None:
    observer = stack.start_all()
    try:
        wait_until(observer.answering, 10, "the loop answering every state")
        killed_ns = stack.kill("sim")
        last_state = [s for s in observer.states_since(0) if s.received_ns <= killed_ns][-1]
        wall = time.time_ns()
        stopped = wait_until(
            lambda: next(
                (s for s in observer.controller_status_since(wall) if s.lifecycle != "active"),
                None,
            ),
            10,
            "the controller to leave active",
        )
        late = observer.commands_since(killed_ns)  # taken once the controller left active
        # States still in flight at the kill arrive after it; the observer may also miss the
        # very last one (state samples are dropped, not queued, under load): allow one more.
        newest = max(s.seq for s in observer.states_since(0) if s.seq >= last_state.seq)
        beyond = [c for c in late if c.state_seq > newest + 1]
        assert not beyond, f"{len(beyond)} commands for states never published (> {newest + 1})"
        # Commands received after the kill are mostly ones sent before it (the observer lags
        # under load); the controller's own counter shows whether it still commands.
        after_stop = wait_until(
            lambda: next(
                (s for s in observer.controller_status_since(stopped.stamp_ns + 1)),
                None,
            ),
            10,
            "the next controller status",
        )
        assert after_stop.commands == stopped.commands, (
            f"the controller still commanded after going {stopped.lifecycle}: "
            f"{stopped.commands} -> {after_stop.commands} commands"
        )
        last_command_ms = (late[-1].received_ns - killed_ns) / 1e6 if late else 0.0
        assert stopped.lifecycle == "faulted" and "silent" in stopped.lifecycle_reason, stopped
        restarted = time.monotonic_ns()
        stack.sim()
        wait_loop_closed(observer, restarted, "after the robot side returned")
        resumed = wait_until(
            lambda: (
                (s := observer.latest_controller_status()) is not None
                and s.stamp_ns > wall
                and s.lifecycle == "active"
                and s
            ),
            15,
            "the controller active again",
        )
        print(
            f"\nrobot side kill: {len(late)} commands after the kill (last {last_command_ms:.1f} "
            f"ms after it, none beyond state {newest + 1}); controller went "
            f"{stopped.lifecycle} ({stopped.lifecycle_reason}); resumed: {resumed.lifecycle}"
        )
        stack.assert_alive("router", "controller", "supervisor", "sim")
    finally:
        observer.close()


def test_supervisor_killed_and_restarted_loop_does_not_notice_config_and_audit_survive(
    stack: Stack,
) -> None:
    observer = stack.start_all()
    try:
        tuned = preset("sawing").model_copy(update={"a": 0.55})
        with stack.http() as api:
            assert api.put(
                "/robots/baxter-left/gains", json=tuned.model_dump(mode="json")
            ).is_success
            limits = SafetyLimits(effort_max=[45.0, 45.0, 45.0, 45.0, 14.0, 14.0, 14.0])
            reply = api.put("/robots/baxter-left/limits", json=limits.model_dump(mode="json"))
            assert reply.status_code == 200, reply.text
            audit_before = api.get("/audit").json()
            gains_before = api.get("/robots/baxter-left/gains").json()
        revision_before = observer.controller_gains()
        assert revision_before is not None

        # A control window of the same length without any fault, to attribute trips.
        control_start = observer.latest_robot_status()
        ticks_later(observer, 3000, "a 3 s control window")
        control_end = observer.latest_robot_status()
        assert control_start is not None and control_end is not None

        stack.kill("supervisor")
        ticks_later(observer, 1000, "1 s without a supervisor")
        stack.supervisor()
        ticks_later(observer, 2000, "2 s with the restarted supervisor")
        fault_end = observer.latest_robot_status()
        assert fault_end is not None

        with stack.http() as api:
            audit_after = api.get("/audit").json()
            gains_after = api.get("/robots/baxter-left/gains").json()
            limits_after = api.get("/robots/baxter-left/limits").json()
        assert gains_after == gains_before, f"gains {gains_before} -> {gains_after}"
        accepted = limits_after["accepted"]
        assert accepted is not None and accepted["effort_max"] == limits.effort_max, limits_after
        before_ids = [e["id"] for e in _entries(audit_before)]
        after_ids = [e["id"] for e in _entries(audit_after)]
        assert set(before_ids) <= set(after_ids), f"audit lost {set(before_ids) - set(after_ids)}"
        revision_after = observer.controller_gains()
        assert revision_after == revision_before, (
            f"the supervisor's restart re-set the controller's gains: revision "
            f"{revision_before.revision} -> {revision_after and revision_after.revision}"
        )
        control_trips = control_end.watchdog_trips - control_start.watchdog_trips
        fault_trips = fault_end.watchdog_trips - control_end.watchdog_trips
        control_missed = control_end.missed_commands - control_start.missed_commands
        fault_missed = fault_end.missed_commands - control_end.missed_commands
        # The claim is "no trip because of the supervisor": it can only be checked against a
        # control window without trips, so a loaded machine fails here, loudly, not silently.
        assert control_trips == 0, (
            f"precondition: {control_trips} watchdog trips in the 3 s control window before "
            f"any fault ({control_missed} missed commands): the machine is too loaded to "
            "attribute trips to the supervisor's kill and restart"
        )
        assert fault_trips == 0, (
            f"{fault_trips} watchdog trips around the supervisor's kill and restart "
            f"({fault_missed} missed commands), none in the control window"
        )
        print(
            f"\nsupervisor kill + restart: gains revision {revision_before.revision} unchanged; "
            f"audit {len(before_ids)} entries kept ({len(after_ids)} now); watchdog trips "
            f"{fault_trips} (control window {control_trips}), missed commands {fault_missed} "
            f"(control {control_missed})"
        )
        stack.assert_alive("router", "controller", "supervisor", "sim")
    finally:
        observer.close()


def _entries(audit: object) -> list[dict[str, object]]:
    """GET /audit's entries (a JSON list of objects with an id); anything else fails here,
    so the audit comparison can never pass by comparing two empty lists."""
    assert isinstance(audit, list) and audit, (
        f"GET /audit: expected a non-empty list, got {audit!r}"
    )
    assert all(isinstance(e, dict) and isinstance(e.get("id"), int) for e in audit), audit
    return audit
