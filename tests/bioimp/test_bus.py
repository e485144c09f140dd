"""The Zenoh helper over two real sessions through a real router on loopback."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import zenoh
from pydantic import BaseModel

from bioimp.runtime.bus import (
    CONTROL,
    STATUS,
    Latest,
    Node,
    Publisher,
    RejectCounter,
    alive,
    declare_token,
    listen_endpoints,
    make_config,
    open_session,
    query,
    serve,
    subscribe,
    watch_liveliness,
)
from bioimp.runtime.settings import ServiceSettings
from schemas import Ack, ErrorReply, Gains, keys, preset
from schemas.messages import Message, Perturbation, Vec3
from tests.conftest import client_settings
from tests.schemas.test_messages import examples
from tests.support import Proc, on_free_port, wait_until

ROBOT = "test-bot"


def test_every_streamed_message_type_crosses_the_router(
    session_factory: Callable[[], zenoh.Session],
) -> None:
    sender, receiver = session_factory(), session_factory()
    streamed = {name: m for name, m in examples().items() if isinstance(m, Message)}
    for name, message in streamed.items():
        key = f"bioimp/{ROBOT}/test/{name}"
        box: Latest[BaseModel] = Latest()
        rejects = RejectCounter(name)
        sub = subscribe(receiver, key, type(message), lambda m, _s, box=box: box.put(m), rejects)
        pub = Publisher(sender, key, type(message), CONTROL)

        def delivered(
            pub: Publisher = pub, box: Latest[BaseModel] = box, message: BaseModel = message
        ) -> bool:
            pub.put(message)  # re-sent until the subscription has propagated through the router
            return box.take(timeout=0.05) == message

        wait_until(delivered, 10, f"{name} to arrive")
        assert rejects.total == 0
        sub.undeclare()
        pub.undeclare()


def test_malformed_payload_is_counted_and_dropped_and_the_subscriber_survives(
    session_factory: Callable[[], zenoh.Session],
) -> None:
    sender, receiver = session_factory(), session_factory()
    key = keys.joint_state(ROBOT)
    good = examples()["JointState"]
    box: Latest[BaseModel] = Latest()
    rejects = RejectCounter("state")
    subscribe(receiver, key, type(good), lambda m, _s: box.put(m), rejects)
    pub = Publisher(sender, key, type(good), CONTROL)
    wait_until(lambda: (pub.put(good), box.take(0.05))[1] == good, 10, "the subscription")
    for junk in (
        b"{",
        b"\x00\xff",
        b'{"seq": "NaN"}',
        good.model_dump_json().replace("0.1", "NaN", 1).encode(),
    ):
        pub.put_raw(junk)
    wait_until(lambda: rejects.total == 4, 5, "4 rejections")
    assert rejects.snapshot() == {"malformed": 2, "validation": 2}
    pub.put(good)
    assert box.take(5) == good


def test_queryable_get_set_and_refusals(session_factory: Callable[[], zenoh.Session]) -> None:
    server, client = session_factory(), session_factory()
    current = {"gains": preset("sawing")}

    def on_set(gains: Gains) -> Ack | ErrorReply:
        if gains.expected_revision not in (None, current["gains"].revision):
            return ErrorReply(error="revision_conflict", detail="stale", side="controller")
        current["gains"] = gains.model_copy(update={"revision": current["gains"].revision + 1})
        return Ack(side="controller", revision=current["gains"].revision)

    rejects = RejectCounter("gains")
    stop = serve(
        server,
        keys.gains(ROBOT),
        Gains,
        lambda: current["gains"],
        on_set,
        rejects,
        side="controller",
    )
    try:
        got = wait_until(
            lambda: query(client, keys.gains(ROBOT), Gains, timeout=0.5), 10, "the queryable"
        )
        assert got[0].value == preset("sawing")
        [ack] = query(client, keys.gains(ROBOT), Ack, payload=preset("disturbance"))
        assert ack.value == Ack(side="controller", revision=1)
        [conflict] = query(
            client,
            keys.gains(ROBOT),
            Ack,
            payload=preset("sawing").model_copy(update={"expected_revision": 0}),
        )
        assert conflict.error is not None and conflict.error.error == "revision_conflict"
        [bad] = query(client, keys.gains(ROBOT), Ack, payload=examples()["EStop"])
        assert (
            bad.error is not None and bad.error.error == "validation" and "pi" in bad.error.detail
        )
        # Structured end to end: the field and pydantic's error type, no text to parse.
        assert ("pi", "missing") in {(v.field, v.type) for v in bad.error.violations}
        assert rejects.snapshot() == {"validation": 1}
        assert current["gains"].beta == preset("disturbance").beta
    finally:
        stop()


def test_liveliness_tokens_appear_and_vanish(session_factory: Callable[[], zenoh.Session]) -> None:
    watcher, service = session_factory(), session_factory()
    changes: list[tuple[str, bool]] = []
    watch_liveliness(watcher, keys.all_health(), lambda k, up: changes.append((k, up)))
    token = declare_token(service, keys.health(ROBOT, "controller"))
    key = keys.health(ROBOT, "controller")
    wait_until(lambda: (key, True) in changes, 10, "the token to appear")
    assert key in alive(watcher, keys.all_health())
    token.undeclare()
    wait_until(lambda: (key, False) in changes, 10, "the token to vanish")


def test_latest_keeps_only_the_newest_and_wake_releases_a_waiter() -> None:
    import threading

    box: Latest[int] = Latest()
    assert box.put(1) is None
    assert box.put(2) == 1  # replaced before anyone took it: handed back to be accounted for
    assert box.take(0) == 2 and box.overwritten == 1
    assert box.take(0) is None
    assert box.put(3) is None and box.take(0) == 3  # 2 was taken: nothing replaced
    results: list[int | None] = []
    waiter = threading.Thread(target=lambda: results.append(box.take(30)))
    waiter.start()
    box.wake()
    waiter.join(10)
    assert results == [None]


def test_a_config_files_endpoints_stand_unless_a_flag_overrides_them(
    procs: Callable[..., Proc], tmp_path: Path
) -> None:
    config = tmp_path / "router.json5"

    def start(port: int) -> int:
        config.write_text(
            json.dumps({"mode": "router", "listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]}})
        )
        router = procs("router", "--zenoh-config", str(config), name="router")
        router.wait_output(f"router ready on tcp/127.0.0.1:{port}", timeout=60)
        return port

    port = on_free_port(start)
    with open_session(ServiceSettings(connect=[f"tcp/127.0.0.1:{port}"]), wait_s=10) as s:
        assert s.zid()

    flagged = ServiceSettings(zenoh_config=config, listen=["tcp/127.0.0.1:1"], connect=["tcp/h:2"])
    assert listen_endpoints(make_config(flagged, mode="router"), "router") == ["tcp/127.0.0.1:1"]
    client = make_config(ServiceSettings(zenoh_config=config, connect=["tcp/h:2"]), mode="client")
    assert json.loads(client.get_json("connect/endpoints")) == ["tcp/h:2"]


def test_a_node_undeclares_in_reverse_and_a_failing_cleanup_stops_nothing(router: str) -> None:
    order: list[str] = []
    node = Node.open(client_settings(router), wait_s=5)
    with node:
        pub = node.publisher(keys.status(ROBOT, "controller"), Ack, STATUS)
        node.own("first", lambda: order.append("first"))
        node.own("broken", lambda: 1 / 0)
        node.own("last", lambda: order.append("last"))
    assert order == ["last", "first"]  # last declared first; the broken one in between
    assert not node._cleanups
    try:  # the publisher was undeclared with the rest, and the session closed
        pub.put(Ack(side="controller", revision=1))
        raised = False
    except zenoh.ZError:
        raised = True
    assert raised


def test_a_status_log_keeps_messages_in_order_and_waits_for_one(router: str) -> None:
    key = keys.status(ROBOT, "robot")
    rejects = RejectCounter("status")
    with (
        Node.open(client_settings(router), wait_s=5) as watcher,
        Node.open(client_settings(router), wait_s=5) as sender,
    ):
        log = watcher.status_log(key, Ack, rejects, keep=3)
        pub = sender.publisher(key, Ack, STATUS)
        revision = iter(range(1, 10_000))

        def first_arrived() -> bool:
            pub.put(Ack(side="robot", revision=next(revision)))  # until the route exists
            return log.latest is not None

        wait_until(first_arrived, 10, "the first status")
        start = log.latest.revision  # type: ignore[union-attr]
        for r in range(start + 1_000, start + 1_005):
            pub.put(Ack(side="robot", revision=r))
        got = log.wait(lambda m: m.revision == start + 1_004, timeout_s=10)
        assert got is not None and got.revision == start + 1_004
        assert [m.revision for m in log.all()] == [start + 1_002, start + 1_003, start + 1_004]
        assert log.wait(lambda m: m.revision < 0, timeout_s=0.05) is None
        sender.session.put(key, b"{not json")
        wait_until(lambda: rejects.total == 1, 10, "the malformed status to be counted")
        assert len(log) == 3


def test_a_status_log_reads_the_messages_stamped_since_a_time(router: str) -> None:
    key = keys.perturb(ROBOT)
    template = Perturbation(seq=0, stamp_ns=1, link="left_hand", force=Vec3(x=1.0), duration_s=0.1)
    with (
        Node.open(client_settings(router), wait_s=5) as watcher,
        Node.open(client_settings(router), wait_s=5) as sender,
    ):
        log = watcher.status_log(key, Perturbation, RejectCounter("since"))
        pub = sender.publisher(key, Perturbation, STATUS)
        seq = iter(range(10_000))

        def routed() -> bool:
            pub.put(template.model_copy(update={"seq": next(seq), "stamp_ns": 1}))
            return log.latest is not None

        wait_until(routed, 10, "the first message")
        for stamp_ns in (10, 20, 30):
            pub.put(template.model_copy(update={"seq": next(seq), "stamp_ns": stamp_ns}))
        assert log.wait(lambda m: m.stamp_ns == 30, timeout_s=10) is not None
        assert [m.stamp_ns for m in log.since(20)] == [20, 30]
