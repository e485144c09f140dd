"""An operator's probe for the multi-host test, run inside a network namespace of its own:

    python -m tests.deploy.probe ENDPOINT ROBOT GAINS_URL TOKEN PATCH_JSON

waits until the loop is closed (controller active and commanding, robot side in torque
mode), PATCHes the gains over HTTP, then waits until the controller reports them over
Zenoh. It prints one JSON line per step as it completes (so the test can run the
healthchecks meanwhile) and exits 0, or exits 1 with the reason on stderr. The checks run as a
process inside the namespace because a Zenoh session's sockets belong to the namespace of the
process that opens them; one process for all steps because starting one costs seconds on a
busy machine.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from typing import Any

from pydantic import BaseModel

TIMEOUT_S = 120.0


def loop_closed(endpoint: str, robot: str) -> dict[str, Any]:
    from bioimp.bus import RejectCounter, open_session, subscribe
    from bioimp.settings import ServiceSettings
    from schemas import keys
    from schemas.status import ControllerStatus, RobotStatus
    from tests.support import wait_until

    latest: dict[str, BaseModel] = {}
    rejects = RejectCounter("probe")
    with open_session(ServiceSettings(connect=[endpoint]), wait_s=TIMEOUT_S) as session:

        def keep(name: str) -> Callable[[BaseModel, object], None]:
            return lambda message, _sample: latest.__setitem__(name, message)

        subscribe(
            session, keys.status(robot, "controller"), ControllerStatus, keep("controller"), rejects
        )
        subscribe(session, keys.status(robot, "robot"), RobotStatus, keep("robot"), rejects)

        def closed() -> bool:
            controller, robot_side = latest.get("controller"), latest.get("robot")
            return (
                isinstance(controller, ControllerStatus)
                and controller.lifecycle == "active"
                and controller.commands > 0
                and isinstance(robot_side, RobotStatus)
                and robot_side.mode == "torque"
            )

        wait_until(closed, TIMEOUT_S, "controller active and commanding, robot in torque mode")
        return {name: model.model_dump() for name, model in latest.items()}


def patch(url: str, token: str, body: str) -> dict[str, Any]:
    import httpx

    response = httpx.patch(
        url,
        content=body,
        headers={"Authorization": f"Bearer {token}", "Content-Type": "application/json"},
        timeout=30.0,
    )
    if response.status_code != 200:
        raise RuntimeError(f"PATCH {url}: {response.status_code} {response.text}")
    return dict(response.json())


def gains(endpoint: str, robot: str, revision: int) -> dict[str, Any]:
    from bioimp.bus import open_session, query
    from bioimp.settings import ServiceSettings
    from schemas import keys
    from schemas.messages import Gains
    from tests.support import wait_until

    with open_session(ServiceSettings(connect=[endpoint]), wait_s=TIMEOUT_S) as session:

        def current() -> Gains | None:
            replies = query(session, keys.gains(robot), Gains, timeout=1.0)
            value = next((r.value for r in replies if r.value is not None), None)
            return value if value is not None and value.revision >= revision else None

        reached = wait_until(current, TIMEOUT_S, f"gains revision {revision}")
        assert reached is not None
        return reached.model_dump()


def session(endpoint: str, robot: str, url: str, token: str, body: str) -> None:
    started = time.monotonic()

    def report(step: str, result: dict[str, Any]) -> None:
        elapsed = round(time.monotonic() - started, 2)
        print(json.dumps({"step": step, "elapsed_s": elapsed, **result}), flush=True)

    report("loop", loop_closed(endpoint, robot))
    applied = patch(url, token, body)
    report("patch", applied)
    report("gains", gains(endpoint, robot, applied["revision"]))


def main(argv: list[str]) -> int:
    try:
        session(*argv)
    except (AssertionError, RuntimeError, ConnectionError) as exc:
        print(f"probe: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
