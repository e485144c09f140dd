"""An intruder for the multi-host test, run in a network namespace of its own:

    python -m tests.deploy.attack ENDPOINT ZENOH_CONFIG ROBOT stream|commands|reset

It connects with the certificate the config names (another service's, stolen), or without
one when the config has none. ``stream``: ROUNDS rounds of a forged joint command and a
forged joint state (valid messages carrying ``probe.FORGED_EFFORT``), then a gains set and a
limits set (both far from the accepted values); ``commands``: the same without the states (for
the robot side's certificate, which owns them); ``reset``: the e-stop reset in every form there is — a set
on ``estop/reset``, a set with ``engaged=false`` on ``estop`` and a published one. It prints one
JSON line with what came back: ``connected``, the session's ``zid`` (the router's log names
the session by it), and per attempt the replies and refusals.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path
from typing import Any

from bioimp.runtime.bus import CONTROL, SAFETY, Publisher, open_session, query
from bioimp.runtime.settings import ServiceSettings
from schemas import keys
from schemas.messages import Ack, EStop, JointCommand, JointState, SafetyLimits
from schemas.presets import preset
from schemas.robot import joint_names
from tests.deploy.probe import FORGED_EFFORT

ROUNDS = 200
PACE_S = 0.005
"""Between rounds: an attack at a rate the loop's own traffic has, not a flood of one core."""


def replies(found: list[Any]) -> dict[str, int]:
    return {
        "acked": sum(r.value is not None for r in found),
        "refused": sum(r.error is not None for r in found),
    }


def stream(session: Any, robot: str, with_states: bool) -> dict[str, Any]:
    commands = Publisher(session, keys.joint_command(robot), JointCommand, CONTROL)
    states = Publisher(session, keys.joint_state(robot), JointState, CONTROL)
    forged = [FORGED_EFFORT] + [0.0] * 6
    pace = threading.Event()
    for i in range(ROUNDS):
        now = time.time_ns()
        commands.put(
            JointCommand(seq=commands.next_seq(), stamp_ns=now, state_seq=i, effort=forged)
        )
        if with_states:
            states.put(
                JointState(
                    seq=states.next_seq(), stamp_ns=now, name=list(joint_names()),
                    position=forged, velocity=[0.0] * 7, effort=[0.0] * 7,
                )
            )  # fmt: skip
        pace.wait(PACE_S)
    gains = preset("sawing").model_copy(update={"a": 0.5})
    limits = SafetyLimits(revision=10_000, command_timeout_s=0.5)
    return {
        "gains": replies(query(session, keys.gains(robot), Ack, gains, 2.0)),
        "limits": replies(query(session, keys.limits(robot), Ack, limits, 2.0)),
        "puts": ROUNDS,
    }


def reset(session: Any, robot: str) -> dict[str, Any]:
    release = EStop(seq=0, stamp_ns=time.time_ns(), engaged=False, reason="intruder")
    published = Publisher(session, keys.estop(robot), EStop, SAFETY)
    published.put(release)
    return {
        "estop_reset": replies(query(session, keys.estop_reset(robot), Ack, release, 2.0)),
        "estop_set_release": replies(query(session, keys.estop(robot), Ack, release, 2.0)),
    }


def main(argv: list[str]) -> int:
    endpoint, config, robot, mode = argv
    settings = ServiceSettings(connect=[endpoint], zenoh_config=Path(config))
    try:
        session = open_session(settings, wait_s=5.0)
    except ConnectionError as exc:
        print(json.dumps({"connected": False, "error": str(exc)[:300]}), flush=True)
        return 0
    zid = str(session.zid())  # the router's log names the session by it
    with session:
        if mode == "reset":
            result = reset(session, robot)
        else:
            result = stream(session, robot, with_states=mode == "stream")
    print(json.dumps({"connected": True, "zid": zid, **result}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
