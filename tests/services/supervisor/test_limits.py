"""Limits writes that do not land everywhere, against sides played by the test over real
Zenoh (``played.py``), or a real controller next to a played robot side: each outcome checked
at the sides themselves."""

from __future__ import annotations

from collections.abc import Callable

import httpx
import pytest

from bioimp.runtime import bus as zbus
from schemas import keys
from schemas.messages import LimitsReport, SafetyLimits
from tests.services.supervisor.conftest import Bus, Stack
from tests.services.supervisor.played import INVALID, PlayedSide
from tests.support import Proc, wait_until

NEW = {"effort_max": [33.0] * 4 + [9.0] * 3}


def audit(api: httpx.Client, robot: str) -> list[dict]:
    return api.get("/audit", params={"limit": 1000, "robot": robot}).json()


def accepted(api: httpx.Client, robot: str) -> SafetyLimits | None:
    """The supervisor's accepted limits (adopted from the sides once both agree)."""
    res = api.get(f"/robots/{robot}/limits")
    body = res.json() if res.status_code == 200 else {}
    return None if body.get("accepted") is None else SafetyLimits.model_validate(body["accepted"])


def controller_limits(bus: Bus, robot: str) -> SafetyLimits:
    replies = zbus.query(bus.session, keys.limits(robot), LimitsReport, timeout=2.0)
    (limits,) = [r.value.limits for r in replies if r.value and r.value.side == "controller"]
    return limits


def test_a_robot_side_that_never_acks_is_partial_ack_and_the_controller_is_rolled_back(
    stack: Stack, api: httpx.Client, bus: Bus, procs: Callable[..., Proc]
) -> None:
    robot = "mute-robot-arm"
    procs(
        "controller", "--robot", robot, "--no-realtime", "--connect", stack.endpoint,
        name=f"controller-{robot}",
    ).wait_output("controller ready", timeout=90)  # fmt: skip
    side = PlayedSide(bus.session, robot, "robot")
    try:
        before = wait_until(lambda: accepted(api, robot), 60, "both sides' limits adopted")
        side.plan["limits"] = ["silent"]

        res = api.put(f"/robots/{robot}/limits", json=NEW)

        assert res.status_code == 503, res.text
        body = res.json()
        assert body["error"] == "partial_ack"
        assert body["sides"] == {"controller": "acked, rolled back", "robot": "no reply"}
        assert controller_limits(bus, robot) == before, "the real controller is rolled back"
        proposal, rollback = side.sets["limits"]
        assert proposal.effort_max == NEW["effort_max"] and rollback == before
        assert side.limits == before
        assert accepted(api, robot) == before
        entry = audit(api, robot)[0]
        assert (entry["action"], entry["result"]) == ("limits.put", "rolled_back")
    finally:
        side.close()


@pytest.mark.parametrize("first", ["refuse", "silent"])
def test_a_failed_rollback_says_so_and_reconciliation_restores_the_accepted_limits(
    api: httpx.Client, bus: Bus, first: str
) -> None:
    """The controller refuses (or never answers) the new limits; the robot side acks them,
    then does not answer their rollback, so it runs limits nobody accepted."""
    robot = f"stuck-arm-{first}"
    controller = PlayedSide(bus.session, robot, "controller", alive=False)
    side = PlayedSide(bus.session, robot, "robot")
    try:
        before = wait_until(lambda: accepted(api, robot), 60, "both sides' limits adopted")
        controller.plan["limits"] = [first]  # then it acks: the rollback, the restore
        side.plan["limits"] = ["ack", "silent"]  # the new limits, then the rollback

        res = api.put(f"/robots/{robot}/limits", json=NEW)

        assert res.status_code == (409 if first == "refuse" else 503), res.text
        body = res.json()
        assert body["sides"]["robot"] == "acked, ROLLBACK FAILED"
        assert "robot did not acknowledge the rollback" in body["detail"]
        entry = next(e for e in audit(api, robot) if e["action"] == "limits.put")
        assert entry["result"] == "rollback_failed"
        # The robot side ran the new limits; the supervisor sends it the accepted ones again.
        wait_until(lambda: side.limits == before, 30, "the accepted limits back at the robot")
        assert controller.limits == before
        restored = [e for e in audit(api, robot) if e["action"] == "limits.restore"]
        assert restored and restored[0]["result"] == "restored"
        assert accepted(api, robot) == before
    finally:
        side.close()
        controller.close()


def test_a_side_refusing_the_limits_as_invalid_is_422_with_its_violations_as_fields(
    api: httpx.Client, bus: Bus
) -> None:
    """The robot side refuses with structured violations (field, pydantic type): they reach
    the API's ``fields`` as they are, and the controller that applied the limits is rolled back."""
    robot = "picky-arm"
    controller = PlayedSide(bus.session, robot, "controller", alive=False)
    side = PlayedSide(bus.session, robot, "robot")
    try:
        before = wait_until(lambda: accepted(api, robot), 60, "both sides' limits adopted")
        side.plan["limits"] = ["invalid"]

        res = api.put(f"/robots/{robot}/limits", json=NEW)

        assert res.status_code == 422, res.text
        body = res.json()
        assert body["error"] == "validation"
        assert body["fields"] == [
            {"field": INVALID.field, "type": INVALID.type, "message": INVALID.message}
        ]
        assert body["sides"]["controller"] == "acked, rolled back"
        assert body["sides"]["robot"].startswith("refused: validation")
        assert controller.limits == before and side.limits == before
        entry = audit(api, robot)[0]
        assert (entry["action"], entry["result"]) == ("limits.put", "rolled_back")
    finally:
        side.close()
        controller.close()
