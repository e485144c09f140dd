"""The REST API against a real controller and sim over a real router (see conftest.py).

Every effect of a write is checked at the process that enforces it, over Zenoh; the
supervisor's own answers are only taken for what they claim about it.
"""

from __future__ import annotations

import json
import threading

import httpx
import pytest
import websockets.sync.client as ws_client

from bioimp.runtime import bus as zbus
from schemas import keys
from schemas.description import RobotDescription
from schemas.messages import Ack, EStopReport, Gains
from schemas.presets import preset
from tests.services.supervisor.conftest import API, ROBOT, Bus, Stack, same_gains
from tests.support import wait_until

R = f"/robots/{ROBOT}"
pytestmark = pytest.mark.usefixtures("estop_released")


def audit_entry(api: httpx.Client, audit_id: int) -> dict:
    entries = {e["id"]: e for e in api.get("/audit", params={"limit": 1000}).json()}
    return entries[audit_id]


def test_put_gains_sets_the_controller_with_the_acked_revision(api: httpx.Client, bus: Bus) -> None:
    before = bus.controller_gains()
    wanted = preset("sawing").model_copy(update={"k_max": [120.0] * 7, "pi": 1.1})

    res = api.put(f"{R}/gains", json=wanted.model_dump())

    assert res.status_code == 200, res.text
    body = res.json()
    at_controller = bus.controller_gains()
    assert body["revision"] == at_controller.revision == before.revision + 1
    assert res.headers["ETag"] == f'"{at_controller.revision}"'
    assert same_gains(at_controller, wanted)
    got = api.get(f"{R}/gains")
    assert got.headers["ETag"] == f'"{at_controller.revision}"'
    assert same_gains(Gains.model_validate(got.json()), wanted)


def test_a_gains_put_is_smoothed_and_audited_with_target_and_applied(
    api: httpx.Client, bus: Bus
) -> None:
    start = preset("sawing").model_copy(update={"k_max": [100.0] * 7, "immediate": True})
    assert api.put(f"{R}/gains", json=start.model_dump()).status_code == 200
    wanted = start.model_copy(update={"k_max": [120.0] * 7, "immediate": False, "smoothing_s": 2})

    res = api.put(f"{R}/gains", json=wanted.model_dump())

    assert res.status_code == 200, res.text
    body = res.json()
    # The ack comes with the first state handled: one or two 1 ms filter steps of 2 s.
    assert all(100.0 < k < 100.1 for k in body["gains_applied"]["k_max"]), body["gains_applied"]
    assert body["gains"]["k_max"] == [120.0] * 7
    entry = audit_entry(api, body["audit_id"])
    assert entry["applied"] == body["gains_applied"] and entry["after"]["k_max"] == [120.0] * 7
    assert same_gains(bus.controller_gains(), wanted)  # the target, at once

    def settling() -> dict | None:
        status = api.get(f"{R}/status").json()["controller"]
        ok = status and status["gains_revision"] == body["revision"] and status["gains_settling"]
        return status if ok else None

    status = wait_until(settling, 10, "a controller status while the gains settle")
    assert status["gains_target"]["k_max"] == [120.0] * 7
    assert all(100.0 < k < 120.0 for k in status["gains_applied"]["k_max"])


def test_gains_with_unstable_damping_are_422_naming_the_field(api: httpx.Client, bus: Bus) -> None:
    before = bus.controller_gains()

    res = api.patch(f"{R}/gains", json={"eta": [1.9, 1.7, 0.8, 0.8, 0.25, 0.23, 0.3]})

    assert res.status_code == 422, res.text
    body = res.json()
    assert body["error"] == "validation"
    assert [(f["field"], f["type"]) for f in body["fields"]] == [("eta.6", "unstable")]
    assert "joint left_w2" in body["detail"] and "1000 Hz" in body["detail"]
    assert bus.controller_gains() == before


def test_patch_merges_onto_the_controllers_gains(api: httpx.Client, bus: Bus) -> None:
    before = bus.controller_gains()

    res = api.patch(
        f"{R}/gains", json={"alpha": 3.5, "b": 11.0}, headers={"If-Match": f'"{before.revision}"'}
    )

    assert res.status_code == 200, res.text
    after = bus.controller_gains()
    assert res.json()["revision"] == after.revision == before.revision + 1
    assert after.alpha == [3.5] * 7 and after.b == 11.0
    expected = before.model_copy(update={"alpha": [3.5] * 7, "b": 11.0})
    assert same_gains(after, expected)  # everything else kept


def test_preset_applies_the_papers_values(api: httpx.Client, bus: Bus) -> None:
    before = bus.controller_gains()

    res = api.post(f"{R}/gains/preset/disturbance")

    assert res.status_code == 200, res.text
    after = bus.controller_gains()
    assert res.json()["revision"] == after.revision == before.revision + 1
    assert same_gains(after, preset("disturbance"))
    assert api.post(f"{R}/gains/preset/nonsense").status_code == 404
    assert bus.controller_gains().revision == after.revision


def test_if_match_refuses_a_stale_revision_with_409(api: httpx.Client, bus: Bus) -> None:
    current = bus.controller_gains()
    stale = f'"{max(current.revision - 1, 0)}"' if current.revision else '"99"'

    put = api.put(f"{R}/gains", json=preset("sawing").model_dump(), headers={"If-Match": stale})
    patch = api.patch(f"{R}/gains", json={"a": 0.2}, headers={"If-Match": stale})
    bad = api.patch(f"{R}/gains", json={"a": 0.2}, headers={"If-Match": "yesterday"})

    for res in (put, patch):
        assert res.status_code == 409, res.text
        assert res.json()["error"] == "revision_conflict"
        assert res.json()["current_revision"] == current.revision
    assert bad.status_code == 422 and bad.json()["fields"][0]["field"] == "If-Match"
    assert bus.controller_gains() == current
    ok = api.patch(f"{R}/gains", json={"a": 0.2}, headers={"If-Match": f'"{current.revision}"'})
    assert ok.status_code == 200 and bus.controller_gains().a == 0.2


@pytest.mark.parametrize(
    ("method", "body", "field"),
    [
        ("put", {**preset("sawing").model_dump(), "k_max": [900.0] * 7}, "k_max.0"),
        ("put", {**preset("sawing").model_dump(), "alpha": [1.0, 2.0]}, "alpha"),
        ("put", {**preset("sawing").model_dump(), "surprise": 1}, "surprise"),
        ("patch", {"k_min": [5, 5, 5, 5, 5, 5, 400]}, "k_min.6"),
        ("patch", {"q_desired": [0, 0, 0, 0, 0, 0, 9.0]}, "q_desired.6"),
        ("patch", {"pi": -1}, "pi"),
    ],
)
def test_invalid_gains_get_422_naming_the_field_and_change_nothing(
    api: httpx.Client, bus: Bus, method: str, body: dict, field: str
) -> None:
    before = bus.controller_gains()

    res = api.request(method.upper(), f"{R}/gains", json=body)

    assert res.status_code == 422, res.text
    problem = res.json()
    assert problem["error"] == "validation"
    assert field in [f["field"] for f in problem["fields"]], problem
    assert bus.controller_gains() == before


def test_nan_and_malformed_json_are_422(api: httpx.Client, bus: Bus) -> None:
    before = bus.controller_gains()
    nan = json.dumps({**preset("sawing").model_dump(), "a": float("nan")})
    for content in (nan, "{not json"):
        res = api.put(f"{R}/gains", content=content, headers={"Content-Type": "application/json"})
        assert res.status_code == 422, res.text
    assert bus.controller_gains() == before


class SlowController:
    """A contract-following controller on another robot id whose sets never ack in time."""

    def __init__(self, session: object, robot: str, delay_s: float) -> None:
        self.gains = preset("sawing")
        self.release = threading.Event()
        self.sets = 0
        rejects = zbus.RejectCounter("slow controller")
        self._stop = zbus.serve(
            session, keys.gains(robot), Gains, lambda: self.gains, self._set, rejects, "controller"
        )  # type: ignore[arg-type]
        self._token = zbus.declare_token(session, keys.health(robot, "controller"))  # type: ignore[arg-type]
        self._delay_s = delay_s

    def _set(self, gains: Gains) -> Ack:
        self.sets += 1
        self.release.wait(self._delay_s)
        return Ack(side="controller", revision=self.gains.revision + 1, applied_at_state_seq=None)

    def close(self) -> None:
        self.release.set()
        self._token.undeclare()
        self._stop()


def test_controller_not_acking_in_time_is_503_and_nothing_is_recorded(
    api: httpx.Client, bus: Bus
) -> None:
    robot = "slow-arm"
    slow = SlowController(bus.session, robot, delay_s=10.0)
    try:
        wait_until(lambda: robot in [r["robot"] for r in api.get("/robots").json()], 60, "slow-arm")
        audit_before = api.get("/audit", params={"robot": robot}).json()
        revision_before = api.get(f"/robots/{robot}/status").json()["gains_revision"]

        res = api.put(f"/robots/{robot}/gains", json=preset("disturbance").model_dump())

        assert res.status_code == 503, res.text
        assert res.json()["sides"] == {"controller": "no reply"}
        assert slow.sets == 1
        status = api.get(f"/robots/{robot}/status").json()
        assert status["gains_revision"] == revision_before  # not recorded as accepted
        applied = [
            e
            for e in api.get("/audit", params={"robot": robot}).json()
            if e["result"] == "applied" and e not in audit_before
        ]
        assert applied == []
    finally:
        slow.close()


def test_unknown_robot_is_404(api: httpx.Client) -> None:
    res = api.get("/robots/nobody-here/gains")
    assert res.status_code == 404 and res.json()["error"] == "not_found"
    assert api.get("/robots/bad id!/gains").status_code in (404, 422)


@pytest.mark.usefixtures("limits_restored")
def test_limits_are_applied_only_with_both_acks(api: httpx.Client, bus: Bus) -> None:
    wanted = {"effort_max": [40, 40, 40, 40, 12, 12, 12], "command_timeout_s": 0.05}

    res = api.put(f"{R}/limits", json=wanted)

    assert res.status_code == 200, res.text
    body = res.json()
    assert set(body["acks"]) >= {"controller", "robot"}
    sides = bus.limits()
    for side in ("controller", "robot"):
        assert sides[side].effort_max == [40.0] * 4 + [12.0] * 3
        assert sides[side].command_timeout_s == 0.05
        assert sides[side].revision == body["revision"]
    view = api.get(f"{R}/limits").json()
    assert view["consistent"] and view["accepted"]["revision"] == body["revision"]


def test_limits_above_the_hard_caps_are_422(api: httpx.Client, bus: Bus) -> None:
    before = bus.limits()
    res = api.put(f"{R}/limits", json={"effort_max": [60, 40, 40, 40, 12, 12, 12]})
    assert res.status_code == 422
    assert res.json()["fields"][0]["field"] == "effort_max.0"
    assert bus.limits() == before


def test_estop_engages_everywhere_and_reset_needs_both_acks(
    stack: Stack, api: httpx.Client, bus: Bus
) -> None:
    res = api.post(f"{R}/estop", json={"reason": "test engage"})

    assert res.status_code == 200, res.text
    wait_until(
        lambda: all(bus.estops()[s].engaged for s in ("controller", "robot", "supervisor")),
        60,
        "every side to latch the e-stop",
    )
    assert api.get(f"{R}/status").json()["estop"]["engaged"] is True

    reset = api.post(f"{R}/estop/reset", json={"reason": "test done"})

    assert reset.status_code == 200, reset.text
    assert set(reset.json()["acks"]) >= {"controller", "robot"}
    assert not any(r.engaged for r in bus.estops().values())
    entries = api.get("/audit", params={"limit": 2}).json()
    assert [e["action"] for e in entries] == ["estop.reset", "estop.engage"]

    # Without the robot side's ack the reset fails and the controller is engaged again.
    assert api.post(f"{R}/estop", json={"reason": "before the sim stops"}).status_code == 200
    wait_until(lambda: (r := bus.estops().get("robot")) and r.engaged, 60, "the sim latched")
    stack.stop("sim")
    try:
        wait_until(lambda: "robot" not in bus.estops(), 60, "the sim gone")

        refused = api.post(f"{R}/estop/reset")

        assert refused.status_code == 503, refused.text
        assert refused.json()["error"] == "unavailable"
        # Only the sides that serve estop/reset answer a reset (the supervisor asks it).
        assert refused.json()["sides"] == {"controller": "acked", "robot": "no reply"}
        controller = wait_until(
            lambda: (r := bus.estops().get("controller")) and r.engaged and r,
            10,
            "controller engaged",
        )
        assert controller.reason.startswith("reset incomplete: robot did not acknowledge")
        assert api.get(f"{R}/status").json()["estop"]["engaged"] is True
        entries = api.get("/audit", params={"limit": 2}).json()
        assert [(e["action"], e["result"]) for e in entries] == [
            ("estop.reset", "refused"),
            ("estop.engage", "engaged"),
        ]
    finally:
        stack.start_sim()
    # The sim started again under the engaged e-stop comes up latched; then both ack.
    again = wait_until(lambda: bus.estops().get("robot"), 10, "the restarted sim's report")
    assert again.engaged
    reset = api.post(f"{R}/estop/reset")
    assert reset.status_code == 200, reset.text
    assert not any(r.engaged for r in bus.estops().values())


def test_estop_without_a_body_is_allowed_too(api: httpx.Client, bus: Bus) -> None:
    assert api.post(f"{R}/estop").status_code == 200
    wait_until(lambda: bus.estops()["controller"].engaged, 60, "controller latched")


def write_routes(openapi: dict) -> list[tuple[str, str]]:
    return [
        (method.upper(), path)
        for path, item in openapi["paths"].items()
        for method in item
        if method in ("put", "patch", "post", "delete")
    ]


def fill(path: str) -> str:
    return path.removeprefix(API).replace("{robot}", ROBOT).replace("{name}", "sawing")


def test_every_write_needs_a_valid_token(api: httpx.Client, anon: httpx.Client, bus: Bus) -> None:
    routes = write_routes(anon.get("/openapi.json").json())
    assert {path for _, path in routes} == {
        f"{API}/robots/{{robot}}/{rest}"
        for rest in ("gains", "gains/preset/{name}", "limits", "estop", "estop/reset")
    } | {f"{API}/estop"}
    gains_before = bus.controller_gains()
    audit_before = api.get("/audit", params={"limit": 1}).json()

    for method, path in routes:
        body = {"reason": "x"} if "estop" in path else preset("sawing").model_dump()
        if "limits" in path:
            body = {}
        missing = anon.request(method, fill(path), json=body)
        assert missing.status_code == 401, (method, path, missing.text)
        assert missing.headers["WWW-Authenticate"] == "Bearer"
        wrong = anon.request(
            method, fill(path), json=body, headers={"Authorization": "Bearer not-the-token-at-all"}
        )
        assert wrong.status_code == 403, (method, path, wrong.text)

    assert bus.controller_gains() == gains_before
    assert not bus.estops()["controller"].engaged
    assert api.get("/audit", params={"limit": 1}).json() == audit_before
    # Reads from loopback are open by default.
    assert anon.get(f"{R}/gains").status_code == 200


def test_audit_records_every_accepted_write(api: httpx.Client, bus: Bus) -> None:
    current = bus.controller_gains()
    writes = [
        ("gains.put", api.put(f"{R}/gains", json=preset("sawing").model_dump())),
        ("gains.patch", api.patch(f"{R}/gains", json={"eta": 0.1})),  # stable on W2 too
        ("gains.preset.disturbance", api.post(f"{R}/gains/preset/disturbance")),
        ("limits.put", api.put(f"{R}/limits", json={"effort_max": [45] * 4 + [14] * 3})),
        ("estop.engage", api.post(f"{R}/estop", json={"reason": "audit test"})),
        ("estop.reset", api.post(f"{R}/estop/reset")),
    ]

    for action, res in writes:
        assert res.status_code == 200, (action, res.text)
        entry = audit_entry(api, res.json()["audit_id"])
        assert entry["action"] == action
        assert entry["who"] == "operator"
        assert entry["result"] in ("applied", "engaged", "reset")
        assert entry["after"] is not None and entry["at"]
    first = audit_entry(api, writes[0][1].json()["audit_id"])
    assert same_gains(current, first["before"])
    assert same_gains(preset("sawing"), first["after"])
    assert first["after"]["revision"] == writes[0][1].json()["revision"]


def test_telemetry_latest_and_stream(stack: Stack, api: httpx.Client) -> None:
    latest = api.get(f"{R}/telemetry").json()
    assert len(latest["joint_state"]["position"]) == 7
    assert len(latest["adaptation"]["stiffness"]) == 7

    url = stack.url.replace("http", "ws") + f"{API}{R}/telemetry/stream?max_hz=50"
    with ws_client.connect(url) as ws:
        frames = [json.loads(ws.recv(timeout=5)) for _ in range(10)]
    pairs = [(f["joint_state"]["seq"], f["adaptation"]["seq"]) for f in frames]
    assert pairs == sorted(pairs) and len(set(pairs)) == len(pairs)  # only new data is sent


def test_a_stream_client_that_never_reads_does_not_hold_anything_up(
    stack: Stack, api: httpx.Client
) -> None:
    url = stack.url.replace("http", "ws") + f"{API}{R}/telemetry/stream"
    # close_timeout: a client that never read has the server's close frame behind its backlog.
    with ws_client.connect(url, max_queue=1, close_timeout=0.2):
        ticks = api.get(f"{R}/status").json()["controller"]["ticks"]
        wait_until(
            lambda: api.get(f"{R}/status").json()["controller"]["ticks"] > ticks,
            60,
            "controller ticks to advance while a stream client stalls",
        )
        state_seq = api.get(f"{R}/telemetry").json()["joint_state"]["seq"]
        wait_until(
            lambda: api.get(f"{R}/telemetry").json()["joint_state"]["seq"] > state_seq,
            60,
            "new states while a stream client stalls",
        )


def test_oversized_bodies_are_413(api: httpx.Client, bus: Bus) -> None:
    before = bus.controller_gains()
    huge = json.dumps({"pi": 1.0, "padding": "x" * 40_000})
    res = api.put(f"{R}/gains", content=huge, headers={"Content-Type": "application/json"})
    assert res.status_code == 413 and res.json()["error"] == "too_large"

    def chunks():  # no Content-Length: the guard must count what arrives
        for _ in range(40):
            yield b"x" * 1000

    res = api.put(f"{R}/gains", content=chunks(), headers={"Content-Type": "application/json"})
    assert res.status_code == 413
    assert bus.controller_gains() == before


def test_metrics_and_health(stack: Stack, anon: httpx.Client) -> None:
    text = anon.get("/metrics").text
    for family in (
        "bioimp_supervisor_requests_total",
        "bioimp_supervisor_replies_total",
        "bioimp_supervisor_estops_total",
        "bioimp_controller_tick_rate_hz",
        "bioimp_controller_latency_p99_us",
        "bioimp_service_alive",
    ):
        assert f"# TYPE {family} " in text, family
    assert 'bioimp_service_alive{robot="baxter-left",service="controller"} 1.0' in text
    assert 'route="/api/v1/robots/{robot}/gains"' in text
    assert anon.get("/healthz").json()["status"] == "ok"
    root = httpx.get(stack.url + "/metrics")
    assert root.status_code == 200 and root.headers["content-type"].startswith("text/plain")


def test_robots_and_status_show_the_live_processes(api: httpx.Client) -> None:
    robots = {r["robot"]: r for r in api.get("/robots").json()}
    assert robots[ROBOT]["services"]["controller"] and robots[ROBOT]["services"]["robot"]
    status = wait_until(
        lambda: (s := api.get(f"{R}/status").json())["controller"] and s["robot_side"] and s,
        60,
        "both statuses",
    )
    assert status["services"] == {**status["services"], "controller": True, "robot": True}
    assert status["robot_side"]["backend"] == "sim"


def described(bus: Bus, robot: str) -> RobotDescription:
    replies = zbus.query(bus.session, keys.description(robot), RobotDescription, timeout=3.0)
    values = [r.value for r in replies if r.value is not None]
    assert len(values) == 1, replies
    return values[0]


def engaged_sides(bus: Bus, robot: str) -> set[str]:
    replies = zbus.query(bus.session, keys.estop(robot), EStopReport, timeout=2.0)
    return {r.value.side for r in replies if r.value is not None and r.value.engaged}


def test_the_description_is_the_robot_sides_for_each_robot(
    api: httpx.Client, bus: Bus, second_robot: str
) -> None:
    for robot, n in ((ROBOT, 7), (second_robot, 6)):
        res = api.get(f"/robots/{robot}/description")
        assert res.status_code == 200, res.text
        body = res.json()
        truth = described(bus, robot).model_dump(exclude={"urdf", "inertia_min"})
        assert body == truth and body["n"] == len(body["joint_names"]) == n, (robot, body)
    assert api.get("/robots/nobody-here/description").json()["error"] == "not_found"
    # A robot the supervisor knows (an e-stop made it) but no robot side answers for: 503.
    assert api.post("/robots/described-by-none/estop").status_code == 200
    res = api.get("/robots/described-by-none/description")
    assert res.status_code == 503 and res.json()["error"] == "unavailable", res.text


def test_estop_all_engages_every_robot_and_reports_the_silent_one(
    api: httpx.Client, bus: Bus, second_robot: str
) -> None:
    both = (ROBOT, second_robot)
    for robot in both:
        if engaged_sides(bus, robot):
            assert api.post(f"/robots/{robot}/estop/reset").status_code == 200
    # One robot's e-stop engages that robot only.
    assert api.post(f"/robots/{second_robot}/estop").status_code == 200
    wait_until(lambda: engaged_sides(bus, second_robot) >= {"controller", "robot"}, 60, "latched")
    assert engaged_sides(bus, ROBOT) == set()
    assert api.post(f"/robots/{second_robot}/estop/reset").status_code == 200
    # A robot known to the supervisor whose sides do not answer (none run under this id).
    assert api.post("/robots/stopped-by-all/estop").status_code == 200

    res = api.post("/estop", json={"reason": "everything stops"})

    assert res.status_code == 200, res.text
    robots = res.json()["robots"]
    for robot in both:
        assert robots[robot]["acknowledged"], robots[robot]
        assert robots[robot]["sides"] == {"controller": "acked", "robot": "acked"}
        assert engaged_sides(bus, robot) >= {"controller", "robot", "supervisor"}
        assert api.get(f"/robots/{robot}/status").json()["estop"]["engaged"] is True
    silent = robots["stopped-by-all"]
    assert not silent["acknowledged"]
    assert silent["sides"] == {"controller": "no reply", "robot": "no reply"}
    entries = {e["id"]: e for e in api.get("/audit", params={"limit": 100}).json()}
    for robot, entry in robots.items():
        audited = entries[entry["audit_id"]]
        assert (audited["robot"], audited["action"], audited["result"]) == (
            robot,
            "estop.engage_all",
            "engaged",
        )
    assert "no reply" in entries[silent["audit_id"]]["detail"]
    # A reset stays per robot: the other robot stays engaged.
    assert api.post(f"/robots/{ROBOT}/estop/reset").status_code == 200
    assert engaged_sides(bus, ROBOT) == set()
    assert engaged_sides(bus, second_robot) >= {"controller", "robot"}
