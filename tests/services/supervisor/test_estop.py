"""The e-stop through the REST API, every effect checked where it stops the motors: at the
controller and the robot side, over Zenoh (their own reports and statuses).

Robot ids other than the stack's get processes of their own (``procs``): a sim (realtime, no
partner) and a controller, or a side played by the test (``played.py``) where a real one
cannot be made to refuse or fall silent.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import httpx
import numpy as np
import pytest
import zenoh

from bioimp.runtime import bus as zbus
from schemas import keys
from schemas.messages import AdaptationState, EStopReport, JointCommand
from schemas.presets import preset
from schemas.status import ControllerStatus, RobotStatus
from tests.services.supervisor.conftest import ROBOT, Bus, Stack, client, same_gains
from tests.services.supervisor.played import PlayedSide
from tests.support import Proc, wait_until

pytestmark = pytest.mark.usefixtures("estop_released")


@dataclass
class Watch:
    """Every status, command and e-stop report of one robot id, as the bus carries them."""

    session: zenoh.Session
    robot: str
    robot_status: list[RobotStatus] = field(default_factory=list)
    controller_status: list[ControllerStatus] = field(default_factory=list)
    commands: list[JointCommand] = field(default_factory=list)

    def __post_init__(self) -> None:
        rejects = zbus.RejectCounter("watch")
        self._subs = [
            zbus.subscribe(
                self.session,
                keys.status(self.robot, "robot"),
                RobotStatus,
                lambda m, _s: self.robot_status.append(m),
                rejects,
            ),
            zbus.subscribe(
                self.session,
                keys.status(self.robot, "controller"),
                ControllerStatus,
                lambda m, _s: self.controller_status.append(m),
                rejects,
            ),
            zbus.subscribe(
                self.session,
                keys.joint_command(self.robot),
                JointCommand,
                lambda m, _s: self.commands.append(m),
                rejects,
            ),
        ]

    def estops(self) -> dict[str, EStopReport]:
        replies = zbus.query(self.session, keys.estop(self.robot), EStopReport, timeout=2.0)
        return {r.value.side: r.value for r in replies if r.value is not None}

    def engaged(self, side: str) -> EStopReport | None:
        """The side's report if it answered engaged (a side may miss a query on a busy host)."""
        report = self.estops().get(side)
        return report if report is not None and report.engaged else None

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


@pytest.fixture
def watch(bus: Bus) -> Iterator[Callable[[str], Watch]]:
    made: list[Watch] = []

    def make(robot: str) -> Watch:
        made.append(Watch(bus.session, robot))
        return made[-1]

    yield make
    for w in made:
        w.close()


def start_sim(procs: Callable[..., Proc], stack: Stack, robot: str, *args: str) -> Proc:
    proc = procs("sim", "--robot", robot, "--connect", stack.endpoint, *args, name=f"sim-{robot}")
    proc.wait_output("sim ready", timeout=90)
    return proc


def start_controller(procs: Callable[..., Proc], stack: Stack, robot: str) -> Proc:
    proc = procs(
        "controller",
        "--robot",
        robot,
        "--no-realtime",
        "--connect",
        stack.endpoint,
        name=f"controller-{robot}",
    )
    proc.wait_output("controller ready", timeout=90)
    return proc


def audit(api: httpx.Client, robot: str) -> list[dict]:
    return api.get("/audit", params={"limit": 1000, "robot": robot}).json()


def engage(stack: Stack, robot: str, reason: str) -> httpx.Response:
    with client(stack, stack.token) as api:
        return api.post(f"/robots/{robot}/estop", json={"reason": reason})


def test_concurrent_engages_for_an_id_never_seen_latch_once_and_bind_what_starts_later(
    stack: Stack,
    api: httpx.Client,
    procs: Callable[..., Proc],
    watch: Callable[[str], Watch],
) -> None:
    robot = "late-arm"
    assert robot not in [r["robot"] for r in api.get("/robots").json()]
    many = 16
    start = threading.Barrier(many)

    def one(i: int) -> httpx.Response:
        start.wait()
        return engage(stack, robot, f"engage {i}")

    with ThreadPoolExecutor(many) as pool:
        replies = list(pool.map(one, range(many)))

    assert [r.status_code for r in replies] == [200] * many, [r.text for r in replies]
    bodies = [r.json() for r in replies]
    assert len({b["seq"] for b in bodies}) == many, "one EStop message per engage"
    entries = [e for e in audit(api, robot) if e["action"] == "estop.engage"]
    assert sorted(e["id"] for e in entries) == sorted(b["audit_id"] for b in bodies)
    assert [e["before"]["engaged"] for e in entries].count(False) == 1, "one latch"
    assert f'bioimp_supervisor_estops_total{{robot="{robot}"}} 1' in api.get("/metrics").text
    view = api.get(f"/robots/{robot}/estop").json()
    assert view["supervisor"]["engaged"] and view["supervisor"]["reason"].startswith("engage ")

    # Nothing ran under that id yet. What starts now is bound from its first status on.
    seen = watch(robot)
    start_sim(procs, stack, robot)
    start_controller(procs, stack, robot)
    wait_until(lambda: seen.robot_status and seen.controller_status, 60, "both first statuses")
    assert seen.robot_status[0].estop_engaged and seen.robot_status[0].mode == "estop"
    assert seen.controller_status[0].estop_engaged
    sides = seen.estops()
    assert sides["robot"].engaged and sides["controller"].engaged, sides
    # The controller takes the sim's states and commands nothing; the sim holds.
    wait_until(
        lambda: (
            (s := seen.controller_status[-1]).last_state_seq is not None and s.last_state_seq > 500
        ),
        60,
        "the controller to have taken 500 states",
    )
    assert seen.commands == []
    assert seen.controller_status[-1].commands == 0
    assert all(s.mode == "estop" for s in seen.robot_status)
    # Each process that appeared was sent the latch again too (if its own query missed it).
    reasserted = {
        e["detail"].split()[0] for e in audit(api, robot) if e["action"] == "estop.reassert"
    }
    assert reasserted == {"controller", "robot"}

    reset = api.post(f"/robots/{robot}/estop/reset")
    assert reset.status_code == 200, reset.text
    assert not any(r.engaged for r in seen.estops().values())


def test_engage_with_the_controller_killed_stops_the_robot_side(
    stack: Stack,
    api: httpx.Client,
    procs: Callable[..., Proc],
    watch: Callable[[str], Watch],
) -> None:
    robot = "orphan-arm"
    seen = watch(robot)
    # Lockstep: the sim steps once per command, so the loop closes on a loaded machine too.
    start_sim(procs, stack, robot, "--clock", "lockstep")
    controller = start_controller(procs, stack, robot)
    wait_until(lambda: len(seen.commands) > 100, 60, "the controller commanding the sim")
    controller.kill()  # SIGKILL: no goodbye on the bus

    res = engage(stack, robot, "controller died")

    assert res.status_code == 200, res.text
    report = wait_until(lambda: seen.engaged("robot"), 10, "the sim latched")
    assert report.reason == "controller died" and report.source == "supervisor:operator"
    since = time.time_ns()
    wait_until(
        lambda: any(s.stamp_ns > since and s.mode == "estop" for s in seen.robot_status),
        10,
        "a sim status in estop mode",
    )
    entry = next(e for e in audit(api, robot) if e["id"] == res.json()["audit_id"])
    assert (entry["action"], entry["result"]) == ("estop.engage", "engaged")


def test_a_side_appearing_under_an_engaged_latch_is_sent_the_estop_again(
    api: httpx.Client, bus: Bus
) -> None:
    """A robot side that never asked (its startup query lost) is still bound: the supervisor
    publishes its latch again when the side's liveliness token appears."""
    robot = "deaf-arm"
    assert api.post(f"/robots/{robot}/estop", json={"reason": "hands off"}).status_code == 200
    side = PlayedSide(bus.session, robot, "robot", alive=False)
    try:
        token = zbus.declare_token(bus.session, keys.health(robot, "robot"))
        sample = wait_until(
            lambda: next((m for m in side.samples if m.engaged), None), 10, "the e-stop again"
        )
        token.undeclare()
    finally:
        side.close()
    assert (sample.reason, sample.source) == ("hands off", "supervisor:operator")
    entry = next(e for e in audit(api, robot) if e["action"] == "estop.reassert")
    assert entry["who"] == "supervisor" and entry["detail"].startswith("robot appeared")


@pytest.mark.parametrize(
    ("answer", "status", "error", "robot_side"),
    [
        ("refuse", 409, "refused", "refused: the played robot refuses"),
        ("silent", 503, "unavailable", "no reply"),
    ],
)
def test_a_reset_one_side_does_not_acknowledge_engages_everything_again(
    stack: Stack,
    api: httpx.Client,
    bus: Bus,
    procs: Callable[..., Proc],
    watch: Callable[[str], Watch],
    answer: str,
    status: int,
    error: str,
    robot_side: str,
) -> None:
    """A real controller and a robot side that refuses the reset, or never answers it."""
    robot = f"half-arm-{answer}"
    seen = watch(robot)
    start_controller(procs, stack, robot)
    side = PlayedSide(bus.session, robot, "robot")
    try:
        assert engage(stack, robot, "before the reset").status_code == 200
        wait_until(lambda: seen.engaged("controller") and side.engaged, 10, "engaged")
        side.plan["estop"] = [answer]

        res = api.post(f"/robots/{robot}/estop/reset")

        assert res.status_code == status, res.text
        body = res.json()
        assert body["error"] == error
        assert body["sides"] == {"controller": "acked", "robot": robot_side}  # resets: estop/reset
        # The controller did reset (it acked), and is engaged again: checked at the controller.
        controller = wait_until(lambda: seen.engaged("controller"), 10, "controller engaged")
        assert controller.reason.startswith("reset incomplete: robot did not acknowledge")
        wait_until(
            lambda: any(m.engaged and m.reason == controller.reason for m in side.samples),
            10,
            "the e-stop again at the robot side",
        )
        assert api.get(f"/robots/{robot}/estop").json()["supervisor"]["engaged"]
        results = [(e["action"], e["result"]) for e in audit(api, robot)[:2]]
        assert results == [("estop.reset", "refused"), ("estop.engage", "engaged")]
    finally:
        side.close()


def test_an_engage_while_a_reset_is_on_its_way_wins(
    stack: Stack,
    api: httpx.Client,
    bus: Bus,
    procs: Callable[..., Proc],
    watch: Callable[[str], Watch],
) -> None:
    """The robot side (stand-in) holds its ack of a reset; meanwhile an operator engages."""
    robot = "racing-arm"
    seen = watch(robot)
    start_controller(procs, stack, robot)
    side = PlayedSide(bus.session, robot, "robot")
    try:
        assert engage(stack, robot, "first").status_code == 200
        wait_until(lambda: seen.engaged("controller") and side.engaged, 10, "engaged")
        side.plan["estop"] = ["hold"]
        with ThreadPoolExecutor(1) as pool:
            resetting = pool.submit(api.post, f"/robots/{robot}/estop/reset")
            wait_until(lambda: side.holding, 10, "the reset at the robot side")
            assert engage(stack, robot, "stop again").status_code == 200
            side.release()  # the robot side acks the reset after all
            res = resetting.result(timeout=30)

        assert res.status_code == 409, res.text
        assert res.json()["detail"].startswith("the e-stop was engaged during the reset")
        assert api.get(f"/robots/{robot}/estop").json()["supervisor"]["engaged"]
        wait_until(lambda: seen.engaged("controller"), 10, "the controller engaged")
        wait_until(lambda: side.engaged, 10, "the robot side engaged")
        entry = audit(api, robot)[0]
        assert (entry["action"], entry["result"]) == ("estop.reset", "refused")
    finally:
        side.close()


def test_gains_set_while_latched_are_acked_and_run_after_the_reset(
    api: httpx.Client, bus: Bus
) -> None:
    r = f"/robots/{ROBOT}"
    assert api.post(f"{r}/estop", json={"reason": "tuning"}).status_code == 200
    wait_until(lambda: bus.estops()["controller"].engaged, 10, "controller latched")
    # gamma = a / (1 + b |eps|) in every AdaptationState names the a and b in force.
    wanted = preset("sawing").model_copy(update={"a": 0.0123, "b": 7.5})

    res = api.put(f"{r}/gains", json=wanted.model_dump())

    assert res.status_code == 200, res.text
    assert res.json()["applied_at_state_seq"] is None, "no state is handled while latched"
    at_controller = bus.controller_gains()
    assert same_gains(at_controller, wanted) and at_controller.revision == res.json()["revision"]
    assert bus.estops()["controller"].engaged

    after_reset: list[AdaptationState] = []
    sub = zbus.subscribe(
        bus.session,
        keys.adaptation(ROBOT),
        AdaptationState,
        lambda m, _s: after_reset.append(m),
        zbus.RejectCounter("test"),
    )
    try:
        assert api.post(f"{r}/estop/reset").status_code == 200
        wait_until(lambda: len(after_reset) >= 50, 30, "50 adaptation messages after the reset")
    finally:
        sub.undeclare()
    for message in after_reset[:50]:
        eps = np.abs(np.array(message.sliding_error))
        assert np.allclose(message.gamma, 0.0123 / (1.0 + 7.5 * eps), rtol=1e-9, atol=0.0)
