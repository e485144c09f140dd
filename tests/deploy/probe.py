"""An operator's probe for the multi-host test, run inside a network namespace of its own:

    python -m tests.deploy.probe ENDPOINT ZENOH_CONFIG ROBOT API_URL TOKEN PATCH_JSON

It reads the bus with the certificate ZENOH_CONFIG names (a read-only identity) and drives the
supervisor over HTTP. Steps, one JSON line each on stdout as it completes; a step marked (go)
first waits for a line on stdin, so the test can run the intruders in between:

1. ``loop``: the loop is closed (controller active and commanding, robot side in torque mode);
   from here it counts forged messages (commands and states carrying ``FORGED_EFFORT``).
2. ``attacked`` (go): the forged messages seen meanwhile, the controller's commands before and
   after, the robot side's modes seen, and the gains the supervisor reads from the controller.
3. ``engaged``: the e-stop engaged over HTTP, both sides report it.
4. ``reset_attacked`` (go): both sides still engaged.
5. ``healed``: reset over HTTP, the loop closed again, a PATCH of the gains acknowledged and
   read back.

Exits 0, or 1 with the reason on stderr. A process of its own because a Zenoh session's
sockets belong to the namespace of the process that opens them.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import zenoh

from bioimp.runtime.bus import open_session, subscribe
from bioimp.runtime.rejects import RejectCounter
from bioimp.runtime.settings import ServiceSettings
from schemas import keys
from schemas.status import ControllerStatus, RobotStatus
from tests.support import wait_until

TIMEOUT_S = 120.0
FORGED_EFFORT = 4.2424242
"""What the intruders' commands carry in effort[0], and their states in position[0]; the
probe looks for its text in the raw samples (decoding 2 kHz of JSON would load the loop's
CPUs): no computed torque or angle prints as exactly this."""
FORGED_TEXT = repr(FORGED_EFFORT).encode()


class Watch:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.controller: ControllerStatus | None = None
        self.robot: RobotStatus | None = None
        self.modes: set[str] = set()
        self.forged_commands = 0
        self.forged_states = 0

    def on_controller(self, status: ControllerStatus, _sample: object) -> None:
        with self.lock:
            self.controller = status

    def on_robot(self, status: RobotStatus, _sample: object) -> None:
        with self.lock:
            self.robot = status
            self.modes.add(status.mode)

    def on_command(self, sample: zenoh.Sample) -> None:
        if FORGED_TEXT in sample.payload.to_bytes():
            with self.lock:
                self.forged_commands += 1

    def on_state(self, sample: zenoh.Sample) -> None:
        if FORGED_TEXT in sample.payload.to_bytes():
            with self.lock:
                self.forged_states += 1

    def commands(self) -> int:
        with self.lock:
            return self.controller.commands if self.controller else 0

    def closed(self, after_commands: int = 0) -> bool:
        with self.lock:
            c, r = self.controller, self.robot
        return (
            c is not None
            and c.lifecycle == "active"
            and c.commands > after_commands
            and r is not None
            and r.mode == "torque"
        )


def go(step: str) -> None:
    if not sys.stdin.readline():
        raise RuntimeError(f"stdin closed before {step}")


def main_steps(endpoint: str, config: str, robot: str, api: str, token: str, body: str) -> None:
    started = time.monotonic()

    def report(step: str, result: dict[str, Any]) -> None:
        elapsed = round(time.monotonic() - started, 2)
        print(json.dumps({"step": step, "elapsed_s": elapsed, **result}), flush=True)

    auth = {"Authorization": f"Bearer {token}"}
    http = httpx.Client(base_url=f"{api}/api/v1/robots/{robot}", headers=auth, timeout=30.0)
    watch = Watch()
    rejects = RejectCounter("probe")
    settings = ServiceSettings(connect=[endpoint], zenoh_config=Path(config))
    with open_session(settings, wait_s=TIMEOUT_S) as session:
        subs = [
            subscribe(session, keys.status(robot, "controller"), ControllerStatus,
                      watch.on_controller, rejects),
            subscribe(session, keys.status(robot, "robot"), RobotStatus, watch.on_robot, rejects),
        ]  # fmt: skip
        raw = [
            session.declare_subscriber(keys.joint_command(robot), watch.on_command),
            session.declare_subscriber(keys.joint_state(robot), watch.on_state),
        ]
        wait_until(watch.closed, TIMEOUT_S, "controller active and commanding, robot in torque")
        with watch.lock:
            watch.modes = {"torque"}
        report("loop", {"commands": watch.commands()})

        go("attacked")
        before = watch.commands()
        # The loop still closes: the controller's count grows and the sim stays in torque.
        wait_until(lambda: watch.closed(before), TIMEOUT_S, "more commands after the attack")
        gains = http.get("/gains")
        with watch.lock:
            seen = {"commands": watch.forged_commands, "states": watch.forged_states}
            modes = sorted(watch.modes)
        report(
            "attacked",
            {
                "forged_seen": seen,
                "commands_before": before,
                "commands_after": watch.commands(),
                "robot_modes": modes,
                "gains_status": gains.status_code,
                "gains": gains.json(),
            },
        )

        engaged = http.post("/estop", json={"reason": "multi-host test"})
        if engaged.status_code != 200:
            raise RuntimeError(f"engage: {engaged.status_code} {engaged.text}")

        def sides_engaged() -> dict[str, Any] | None:
            view = http.get("/estop").json()
            sides = view.get("sides", {})
            ok = all(sides.get(s) and sides[s]["engaged"] for s in ("controller", "robot"))
            return view if ok else None

        wait_until(sides_engaged, TIMEOUT_S, "both sides to report the e-stop engaged")
        report("engaged", {})

        go("reset_attacked")
        view = http.get("/estop").json()
        report("reset_attacked", {"estop": view})

        reset = http.post("/estop/reset", json={"reason": "multi-host test done"})
        if reset.status_code != 200:
            raise RuntimeError(f"reset: {reset.status_code} {reset.text}")
        after_reset = watch.commands()
        wait_until(lambda: watch.closed(after_reset), TIMEOUT_S, "the loop closed after reset")
        patched = http.patch("/gains", content=body, headers={"Content-Type": "application/json"})
        if patched.status_code != 200:
            raise RuntimeError(f"PATCH gains: {patched.status_code} {patched.text}")
        report("healed", {"patch": patched.json(), "gains": http.get("/gains").json()})
        for sub in (*subs, *raw):
            sub.undeclare()


def main(argv: list[str]) -> int:
    try:
        main_steps(*argv)
    except (AssertionError, RuntimeError, ConnectionError, httpx.HTTPError) as exc:
        print(f"probe: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
