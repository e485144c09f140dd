"""The energy tank seen from the supervisor: a depletion is audited, and e-stops the robot when
the supervisor is configured to (``--estop-on-tank-depleted``). Against the package's real
stack (a realtime sawing sim: the partner keeps the arm moving, so a tiny tank drains)."""

from __future__ import annotations

import httpx

from schemas.messages import Tank
from schemas.presets import preset
from tests.services.supervisor.conftest import ROBOT, Bus, Stack, client
from tests.support import wait_until

R = f"/robots/{ROBOT}"


def depletions(api: httpx.Client) -> list[dict]:
    entries = api.get("/audit", params={"limit": 1000}).json()
    return [e for e in entries if e["action"] == "tank.depleted"]


def test_a_depleted_tank_is_audited_and_can_e_stop_the_robot(stack: Stack, bus: Bus) -> None:
    previous_args = stack.supervisor_args
    stack.stop("supervisor")
    stack.start_supervisor(*previous_args, "--estop-on-tank-depleted")
    try:
        with client(stack, stack.token) as api:
            if any(r.engaged for r in bus.estops().values()):
                assert api.post(f"{R}/estop/reset").status_code == 200
            before = len(depletions(api))
            tiny = Tank(capacity_j=0.02, initial_j=0.02, floor_j=0.01)
            gains = preset("sawing").model_copy(update={"tank": tiny, "immediate": True})
            res = api.put(f"{R}/gains", json=gains.model_dump())
            assert res.status_code == 200, res.text
            assert res.json()["gains"]["tank"] == tiny.model_dump()

            entry = wait_until(
                lambda: (found := depletions(api)[: len(depletions(api)) - before]) and found[0],
                60,
                "a tank.depleted audit entry",
            )
            assert entry["who"] == "supervisor" and entry["result"] == "depleted"
            assert entry["after"]["tank_depletions"] >= 1
            wait_until(
                lambda: all(r.engaged for r in bus.estops().values()) and bus.estops(),
                30,
                "the e-stop engaged on every side",
            )
            status = api.get(f"{R}/status").json()["controller"]
            assert status["tank_depletions"] >= 1
    finally:
        stack.stop("supervisor")
        stack.start_supervisor(*previous_args)
        with client(stack, stack.token) as api:
            if any(r.engaged for r in bus.estops().values()):
                assert api.post(f"{R}/estop/reset").status_code == 200
            assert api.put(f"{R}/gains", json=preset("sawing").model_dump()).status_code == 200
