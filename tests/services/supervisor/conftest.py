"""One real stack for the supervisor's tests: router, controller, realtime sim and
`bioimp supervisor` as subprocesses, an httpx client on its HTTP port and a Zenoh session
that asks the controller and the robot side directly (never the supervisor)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest
import zenoh

from bioimp.runtime.bus import open_session, query
from bioimp.runtime.settings import ServiceSettings
from schemas import keys
from schemas.messages import EStopReport, Gains, LimitsReport, SafetyLimits
from tests.support import Proc, on_free_port, wait_until

ROBOT = "baxter-left"
SECOND = "ur5"
"""A second robot id, a 6-joint UR5 (sim and controller), for the tests of several robots."""
API = "/api/v1"


@dataclass
class Stack:
    log_dir: Path
    endpoint: str
    state_dir: Path
    port: int = 0
    procs: dict[str, Proc] = field(default_factory=dict)
    stopped: list[Proc] = field(default_factory=list)
    supervisor_args: tuple[str, ...] = ()
    starts: int = 0

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def token(self) -> str:
        line = (self.state_dir / "tokens").read_text().strip().splitlines()[-1]
        return line.partition(":")[2]

    def start(self, name: str, *args: str, ready: str) -> Proc:
        self.starts += 1
        proc = Proc([*args, "--connect", self.endpoint], self.log_dir, f"{name}-{self.starts}")
        self.procs[name] = proc
        proc.wait_output(ready, timeout=90)  # a loaded CI machine can be slow to start
        return proc

    def stop(self, name: str) -> None:
        proc = self.procs.pop(name)
        code = proc.stop(timeout=15)
        assert code == 0, f"{name} exited {code}:\n{proc.log_path.read_text()[-3000:]}"
        self.stopped.append(proc)

    def start_controller(self) -> Proc:
        return self.start(
            "controller",
            "controller",
            "--preset",
            "sawing",
            "--no-realtime",
            ready="controller ready",
        )

    def start_sim(self) -> Proc:
        # Sawing: the partner keeps pulling, so the law keeps adapting and the plots move.
        return self.start("sim", "sim", "--scenario", "sawing", ready="sim ready")

    def start_supervisor(self, *extra: str) -> Proc:
        self.supervisor_args = extra

        def start(port: int) -> Proc:
            self.port = port
            return self.start(
                "supervisor",
                "supervisor",
                "--port",
                str(port),
                "--state-dir",
                str(self.state_dir),
                *extra,
                ready="supervisor ready",
            )

        return on_free_port(start)

    def close(self) -> None:
        for proc in reversed(list(self.procs.values())):
            proc.stop()
        self.procs.clear()


class Bus:
    """Direct Zenoh access to the enforcing processes: the tests' source of truth."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session

    def controller_gains(self) -> Gains:
        replies = query(self.session, keys.gains(ROBOT), Gains, timeout=2.0)
        values = [r.value for r in replies if r.value is not None]
        assert len(values) == 1, f"expected one controller reply, got {replies}"
        return values[0]

    def limits(self) -> dict[str, SafetyLimits]:
        replies = query(self.session, keys.limits(ROBOT), LimitsReport, timeout=2.0)
        return {r.value.side: r.value.limits for r in replies if r.value is not None}

    def estops(self) -> dict[str, EStopReport]:
        replies = query(self.session, keys.estop(ROBOT), EStopReport, timeout=2.0)
        return {r.value.side: r.value for r in replies if r.value is not None}


def same_gains(a: Gains, b: Gains | dict[str, Any]) -> bool:
    other = b if isinstance(b, Gains) else Gains.model_validate(b)
    skip = {"revision", "expected_revision"}
    return a.model_dump(exclude=skip) == other.model_dump(exclude=skip)


def client(stack: Stack, token: str | None) -> httpx.Client:
    headers = {} if token is None else {"Authorization": f"Bearer {token}"}
    return httpx.Client(base_url=stack.url + API, headers=headers, timeout=10.0)


def services_alive(api: httpx.Client) -> dict[str, bool]:
    robots = {r["robot"]: r["services"] for r in api.get("/robots").json()}
    return robots.get(ROBOT, {})


def wait_stack_ready(api: httpx.Client) -> None:
    wait_until(
        lambda: all(services_alive(api).get(s) for s in ("controller", "robot", "supervisor")),
        60,
        "the supervisor to see controller and robot alive",
    )
    wait_until(
        lambda: (
            (t := api.get(f"/robots/{ROBOT}/telemetry").json())["joint_state"] and t["adaptation"]
        ),
        60,
        "telemetry to reach the supervisor",
    )


@pytest.fixture(scope="package")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    root = tmp_path_factory.mktemp("supervisor-stack")
    stack = Stack(root, "", root / "state")

    def start_router(port: int) -> None:
        stack.endpoint = f"tcp/127.0.0.1:{port}"
        router = Proc(["router", "--listen", stack.endpoint], root, "router")
        stack.procs["router"] = router
        router.wait_output("router ready", timeout=90)

    try:
        on_free_port(start_router)
        stack.start_controller()
        stack.start_sim()
        stack.start_supervisor()  # no token configured: it generates one into the state dir
        with client(stack, stack.token) as api:
            wait_stack_ready(api)
        yield stack
    finally:
        stack.close()


@pytest.fixture(scope="module")
def second_robot(stack: Stack) -> Iterator[str]:
    """A UR5 under robot id SECOND on the same router and supervisor, for one module; its
    e-stop released and its processes stopped after it."""
    names = ("sim-" + SECOND, "controller-" + SECOND)
    try:
        stack.start(names[0], "sim", "--robot", SECOND, "--model", "ur5", ready="sim ready")
        stack.start(
            names[1],
            "controller",
            "--robot",
            SECOND,
            "--preset",
            "ur5",
            "--no-realtime",
            ready="controller ready",
        )
        with client(stack, stack.token) as api:
            wait_until(
                lambda: (
                    (t := api.get(f"/robots/{SECOND}/telemetry")).status_code == 200
                    and t.json()["joint_state"]
                    and t.json()["adaptation"]
                ),
                60,
                f"telemetry of {SECOND} at the supervisor",
            )
            yield SECOND
            if api.get(f"/robots/{SECOND}/status").json()["estop"]["engaged"]:
                assert api.post(f"/robots/{SECOND}/estop/reset").status_code == 200
    finally:
        for name in reversed(names):
            if name in stack.procs:
                stack.stop(name)


@pytest.fixture(scope="package")
def bus(stack: Stack) -> Iterator[Bus]:
    with open_session(ServiceSettings(connect=[stack.endpoint]), wait_s=5) as session:
        yield Bus(session)


@pytest.fixture
def api(stack: Stack) -> Iterator[httpx.Client]:
    """Authorised client for the supervisor currently running (restarts change its port)."""
    with client(stack, stack.token) as c:
        yield c


@pytest.fixture
def anon(stack: Stack) -> Iterator[httpx.Client]:
    with client(stack, None) as c:
        yield c


@pytest.fixture
def estop_released(api: httpx.Client, bus: Bus) -> None:
    """Start with no e-stop latched anywhere (an earlier test may have engaged it)."""
    if any(r.engaged for r in bus.estops().values()):
        assert api.post(f"/robots/{ROBOT}/estop/reset").status_code == 200
    wait_until(lambda: not any(r.engaged for r in bus.estops().values()), 60, "e-stop released")


@pytest.fixture
def limits_restored(api: httpx.Client, bus: Bus) -> Iterator[None]:
    """Put the limits in force before the test back after it (on both sides, through the
    API): the next test must not run with a timeout or caps this one set."""
    before = bus.limits()["controller"]
    yield
    res = api.put(f"/robots/{ROBOT}/limits", json=before.model_dump(exclude={"revision"}))
    assert res.status_code == 200, res.text
    skip = {"revision"}
    restored = {side: lim.model_dump(exclude=skip) for side, lim in bus.limits().items()}
    assert restored == {s: before.model_dump(exclude=skip) for s in ("controller", "robot")}
