"""Restarts: the supervisor's state survives its own restart without touching the loop; a
restarted controller or robot side gets the last accepted gains and limits back; limits never
end up applied on one side only."""

from __future__ import annotations

import os
import stat
import threading

import httpx
import pytest

from bioimp.runtime import bus as zbus
from schemas import keys
from schemas.messages import Ack, ErrorReply, LimitsReport, SafetyLimits
from schemas.presets import preset
from tests.services.supervisor.conftest import ROBOT, Bus, Stack, client, same_gains, services_alive
from tests.support import wait_until

R = f"/robots/{ROBOT}"
pytestmark = pytest.mark.usefixtures("estop_released")


def audit(api: httpx.Client, **params: object) -> list[dict]:
    return api.get("/audit", params={"limit": 1000, **params}).json()


def controller_ticks(api: httpx.Client) -> int:
    """Ticks in the latest controller status; -1 until a (1 Hz) status arrived."""
    status = api.get(f"{R}/status").json()["controller"]
    return -1 if status is None else int(status["ticks"])


def test_generated_token_file_is_private(stack: Stack) -> None:
    path = stack.state_dir / "tokens"
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    first_log = next(
        p for p in stack.stopped + list(stack.procs.values()) if "supervisor" in p.name
    )
    assert f"generated a write token for 'operator' in {path}" in first_log.output


def test_supervisor_restart_keeps_state_and_leaves_the_loop_alone(stack: Stack, bus: Bus) -> None:
    with client(stack, stack.token) as api:
        applied = api.put(
            f"{R}/gains",
            json=preset("sawing").model_copy(update={"k_max": [90.0] * 7}).model_dump(),
        ).json()
        limits = api.put(f"{R}/limits", json={"effort_max": [42] * 4 + [13] * 3}).json()
        history = audit(api)
    stack.stop("supervisor")
    # While it is down someone changes the gains at the controller directly.
    external = preset("disturbance")
    replies = zbus.query(bus.session, keys.gains(ROBOT), Ack, external, timeout=3.0)
    assert replies and replies[0].value is not None, replies
    revision_outside = bus.controller_gains().revision
    assert revision_outside == applied["revision"] + 1

    stack.start_supervisor("--require-read-token")

    with client(stack, stack.token) as api, client(stack, None) as anon:
        entries = wait_until(
            lambda: [
                e
                for e in audit(api)
                if e["action"] == "gains.reconcile" and e["after"]["revision"] == revision_outside
            ],
            60,
            "the new supervisor to adopt the controller's gains",
        )
        assert entries[0]["result"] == "adopted" and entries[0]["who"] == "supervisor"
        assert entries[0]["before"]["revision"] == applied["revision"]
        # The controller stayed the truth: nothing was re-applied, the loop kept running.
        assert bus.controller_gains().revision == revision_outside
        assert same_gains(bus.controller_gains(), external)
        ticks = wait_until(lambda: controller_ticks(api) + 1, 60, "a controller status") - 1
        wait_until(lambda: controller_ticks(api) > ticks, 60, "controller ticks advancing")
        # State kept: the audit log and the accepted limits are still there.
        ids = {e["id"] for e in audit(api)}
        assert {e["id"] for e in history} <= ids
        assert api.get(f"{R}/status").json()["limits_revision"] == limits["revision"]
        assert api.get(f"{R}/gains").headers["ETag"] == f'"{revision_outside}"'
        # --require-read-token: reads now need the token too.
        assert anon.get(f"{R}/gains").status_code == 401
        assert anon.get("/audit").status_code == 401
        assert anon.get("/healthz").status_code == 200  # probes stay open


def test_controller_restart_gets_the_accepted_gains_and_limits_back(stack: Stack, bus: Bus) -> None:
    wanted = preset("sawing").model_copy(update={"k_max": [80.0] * 7, "delta": 0.009})
    with client(stack, stack.token) as api:
        assert api.put(f"{R}/gains", json=wanted.model_dump()).status_code == 200
        lim = api.put(f"{R}/limits", json={"effort_max": [38] * 4 + [11] * 3})
        assert lim.status_code == 200, lim.text
        accepted_limits = SafetyLimits.model_validate(lim.json()["limits"])
        stack.stop("controller")
        wait_until(lambda: not services_alive(api)["controller"], 60, "controller gone")

        # Absent controller: 503, and the attempt is not what gets restored later.
        absent = api.put(f"{R}/gains", json=preset("disturbance").model_dump())
        assert absent.status_code == 503, absent.text
        assert absent.json()["sides"] == {"controller": "no reply"}

        stack.start_controller()
        wait_until(
            lambda: same_gains(bus.controller_gains(), wanted), 60, "accepted gains restored"
        )
        restored = bus.controller_gains()
        assert restored.revision == 1  # a fresh controller, one change: the restore
        wait_until(
            lambda: bus.limits().get("controller") == accepted_limits,
            60,
            "accepted limits restored at the controller",
        )
        actions = {(e["action"], e["result"]) for e in audit(api)[:10]}
        assert ("gains.restore", "restored") in actions
        assert ("limits.restore", "restored") in actions
        assert api.get(f"{R}/gains").json()["revision"] == 1


class RefusingRobotSide:
    """A robot side that reports limits and refuses every change (contract error reply)."""

    def __init__(self, session: object, limits: SafetyLimits) -> None:
        self.sets = 0
        self._limits = limits
        self._lock = threading.Lock()
        self._stop = zbus.serve(
            session,  # type: ignore[arg-type]
            keys.limits(ROBOT),
            SafetyLimits,
            lambda: LimitsReport(side="robot", limits=self._limits),
            self._refuse,
            zbus.RejectCounter("refusing robot"),
            "robot",
        )

    def _refuse(self, _limits: SafetyLimits) -> ErrorReply:
        with self._lock:
            self.sets += 1
        return ErrorReply(error="refused", detail="robot side is busy", side="robot")

    def close(self) -> None:
        self._stop()


def test_limits_change_nowhere_without_the_robot_side(stack: Stack, bus: Bus) -> None:
    with client(stack, stack.token) as api:
        ok = api.put(f"{R}/limits", json={"effort_max": [44] * 4 + [14] * 3})
        assert ok.status_code == 200, ok.text
        accepted = SafetyLimits.model_validate(ok.json()["limits"])
        stack.stop("sim")
        wait_until(lambda: not services_alive(api)["robot"], 60, "robot side gone")

        missing = api.put(f"{R}/limits", json={"effort_max": [30] * 4 + [9] * 3})

        assert missing.status_code == 503, missing.text
        assert missing.json()["sides"] == {"controller": "unchanged", "robot": "no reply"}
        assert bus.limits() == {"controller": accepted}

        # A robot side that answers but refuses: the controller acks and is rolled back.
        refusing = RefusingRobotSide(bus.session, accepted)
        try:
            partial = api.put(f"{R}/limits", json={"effort_max": [30] * 4 + [9] * 3})
        finally:
            refusing.close()
        assert partial.status_code == 409, partial.text
        sides = partial.json()["sides"]
        assert sides["controller"] == "acked, rolled back"
        assert sides["robot"].startswith("refused")
        assert bus.limits()["controller"] == accepted
        assert [e["result"] for e in audit(api, limit=1)] == ["rolled_back"]

        # The robot side comes back with its defaults: the supervisor restores the accepted.
        stack.start_sim()
        wait_until(
            lambda: bus.limits().get("robot") == accepted, 60, "accepted limits at the robot side"
        )
        assert bus.limits()["controller"] == accepted


def test_limits_diverged_while_the_supervisor_was_down_get_the_accepted_ones_on_both_sides(
    stack: Stack, bus: Bus
) -> None:
    with client(stack, stack.token) as api:
        ok = api.put(f"{R}/limits", json={"effort_max": [41] * 4 + [12] * 3})
        assert ok.status_code == 200, ok.text
        accepted = SafetyLimits.model_validate(ok.json()["limits"])
    stack.stop("supervisor")
    # While it is down: someone sets other limits on both sides directly (the controller is
    # then ahead of the record), and the robot side restarts with its defaults (behind).
    other = accepted.model_copy(
        update={"effort_max": [35.0] * 4 + [10.0] * 3, "revision": accepted.revision + 1}
    )
    acks = zbus.query(bus.session, keys.limits(ROBOT), Ack, other, timeout=3.0)
    assert {a.value.side for a in acks if a.value} == {"controller", "robot"}, acks
    stack.stop("sim")
    stack.start_sim()
    wait_until(
        lambda: bus.limits() == {"controller": other, "robot": SafetyLimits()},
        60,
        "the two sides diverged",
    )

    stack.start_supervisor()

    wait_until(
        lambda: bus.limits() == {"controller": accepted, "robot": accepted},
        60,
        "the accepted limits on both sides",
    )
    with client(stack, stack.token) as api:
        restores = [e for e in audit(api, limit=10) if e["action"] == "limits.restore"]
        assert {e["detail"].split()[0]: e["result"] for e in restores[:2]} == {
            "controller": "restored",
            "robot": "restored",
        }
        view = api.get(f"{R}/limits").json()
        assert view["consistent"] and view["accepted"] == accepted.model_dump(mode="json")


def test_a_change_at_the_controller_behind_the_running_supervisor_is_adopted_and_audited(
    stack: Stack, bus: Bus
) -> None:
    """A set that bypasses the API (a ROS 2 parameter through the ROS 2 gateway, any client on
    the bus the ACL lets write) still leaves an audit entry: the status shows a revision the
    supervisor did not accept, and it adopts the controller's gains as the record."""
    with client(stack, stack.token) as api:
        before = bus.controller_gains()
        outside = before.model_copy(update={"k_max": [77.0] * 7, "revision": 0})
        replies = zbus.query(bus.session, keys.gains(ROBOT), Ack, outside, timeout=3.0)
        assert replies and replies[0].value is not None, replies
        revision = bus.controller_gains().revision
        assert revision == before.revision + 1
        entry = wait_until(
            lambda: next(
                (
                    e
                    for e in audit(api, robot=ROBOT)
                    if e["action"] == "gains.reconcile" and e["after"]["revision"] == revision
                ),
                None,
            ),
            30,
            "the running supervisor to adopt the change made behind it",
        )
        assert (entry["who"], entry["result"]) == ("supervisor", "adopted")
        assert entry["after"]["k_max"] == [77.0] * 7
        assert api.get(f"{R}/gains").json()["revision"] == revision
        assert api.get(f"{R}/status").json()["gains_revision"] == revision
