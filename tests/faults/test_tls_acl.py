"""The bus's access-control list, cell by cell: docs/deploy.md's table against a real router.

``bioimp certs`` makes a CA, a certificate per identity (and one more, common name
``intruder``, from the same CA) and the router's config (mutual TLS + ``bioimp.ops.secure.acl()``);
a real ``bioimp router --zenoh-config`` runs it. The test reads the table in docs/deploy.md and,
for every row, has every identity try the row's message over its own mutual-TLS session:
each ✓ must get through and each ✗ must not. Identities write under a robot id of their own
(``acl-<identity>``), so whoever receives a message knows who sent it. The *no certificate*
column (and a certificate from another CA) is the connection test: no session at all.
"""

from __future__ import annotations

import json
import re
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh

from bioimp.ops.secure import ACL_TRACE_RUST_LOG, CONFIG, IDENTITIES, ROUTER, make_bundle
from bioimp.runtime.bus import open_session
from bioimp.runtime.settings import ServiceSettings
from tests.support import REPO, Proc, on_free_port, wait_until

DOC = REPO / "docs" / "deploy.md"
INTRUDER = "intruder"
COLUMNS = {**{name: name for name in IDENTITIES}, "another CN": INTRUDER}
NO_CERT = "no certificate"
REFUSED_WAIT_S = 2.0
"""How long a refused declaration is given to show up anyway, after the allowed ones have."""


@dataclass(frozen=True)
class Row:
    what: str
    key: str
    message: str
    allowed: frozenset[str]  # identities (and INTRUDER) with ✓
    no_cert: bool


def acl_table() -> list[Row]:
    """The rows of docs/deploy.md's access-control table."""
    lines = DOC.read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("| what | key | message |"))
    header = [c.strip() for c in lines[start].strip("|").split("|")]
    assert header[3:] == [*COLUMNS, NO_CERT], f"the table's columns changed: {header}"
    rows = []
    for line in lines[start + 2 :]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip("|").split("|")]
        marks = dict(zip(header[3:], cells[3:], strict=True))
        assert set(marks.values()) <= {"✓", "✗"}, line
        rows.append(
            Row(
                what=cells[0],
                key=cells[1].strip("`"),
                message=cells[2],
                allowed=frozenset(COLUMNS[c] for c in COLUMNS if marks[c] == "✓"),
                no_cert=marks[NO_CERT] == "✓",
            )
        )
    return rows


ROWS = acl_table()


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("tls")
    ours, foreign = root / "ours", root / "foreign"
    # INTRUDER: our CA, a common name the ACL does not know (a mis-issued certificate).
    make_bundle(ours, (*IDENTITIES, INTRUDER), hosts=["localhost"], ips=["127.0.0.1"])
    make_bundle(foreign, ("supervisor",))
    return {"ours": ours, "foreign": foreign, "root": root}


@pytest.fixture(scope="module")
def tls_router(pki: dict[str, Path]) -> Iterator[tuple[str, Proc]]:
    """One router for the module: its ACL is stateless; sessions write under their own ids."""
    config = pki["ours"] / ROUTER / CONFIG
    started: list[Proc] = []

    def start(port: int) -> str:
        endpoint = f"tls/127.0.0.1:{port}"
        args = ["router", "--zenoh-config", str(config), "--listen", endpoint]
        env = {"RUST_LOG": ACL_TRACE_RUST_LOG}  # each refused message logged
        started.append(Proc(args, pki["root"], "tls-router", env=env))
        started[-1].wait_output("router ready")
        return endpoint

    try:
        endpoint = on_free_port(start)
        yield endpoint, started[-1]
    finally:
        for proc in started:
            proc.stop()


def open_as(endpoint: str, pki: dict[str, Path], name: str) -> zenoh.Session:
    settings = ServiceSettings(connect=[endpoint], zenoh_config=pki["ours"] / name / CONFIG)
    return open_session(settings, wait_s=10)


@pytest.fixture(scope="module")
def sessions(
    tls_router: tuple[str, Proc], pki: dict[str, Path]
) -> Iterator[tuple[dict[str, zenoh.Session], dict[str, zenoh.Session]]]:
    """(tryers, ends): every identity's session that tries the cell, and a second session per
    identity for the other end of the probe. Two, because a session delivers its own puts,
    queries and tokens to itself without the router: no ACL sees those."""
    endpoint, _router = tls_router
    tryers = {name: open_as(endpoint, pki, name) for name in COLUMNS.values()}
    ends = {name: open_as(endpoint, pki, name) for name in IDENTITIES}
    yield tryers, ends
    for session in (*tryers.values(), *ends.values()):
        session.close()


Sessions = tuple[dict[str, zenoh.Session], dict[str, zenoh.Session]]


def key_of(identity: str, suffix: str) -> str:
    return f"bioimp/acl-{identity}/{suffix}"


def sender(key: str) -> str:
    return key.split("/")[1].removeprefix("acl-")


def first_allowed(message: str, key: str) -> str:
    """An identity the table lets send ``message`` on ``key`` (the other end of a probe)."""
    row = next(r for r in ROWS if r.message == message and r.key == key)
    return sorted(row.allowed)[0]


class Seen:
    def __init__(self) -> None:
        self.senders: set[str] = set()
        self.lock = threading.Lock()

    def add(self, key: str) -> None:
        self.add_name(sender(key))

    def add_name(self, name: str) -> None:
        with self.lock:
            self.senders.add(name)

    def get(self) -> set[str]:
        with self.lock:
            return set(self.senders)


def probe_put(
    row: Row, tryers: dict[str, zenoh.Session], ends: dict[str, zenoh.Session]
) -> set[str]:
    seen = Seen()
    sub = ends["recorder"].declare_subscriber(
        f"bioimp/*/{row.key}", lambda s: seen.add(str(s.key_expr))
    )
    try:

        def one_round() -> bool:
            for name, session in tryers.items():
                session.put(key_of(name, row.key), name.encode())
            return row.allowed <= seen.get()

        wait_until(one_round, 20, f"{sorted(row.allowed)} to get through ({row.what})")
        for _ in range(20):  # more refused puts, each round followed by allowed ones
            one_round()
        wait_until(one_round, 10, "the last round")
        if not row.allowed:  # no allowed put to wait for: give a refused one time to arrive
            threading.Event().wait(REFUSED_WAIT_S)
        return seen.get()
    finally:
        sub.undeclare()


def probe_token(
    row: Row, tryers: dict[str, zenoh.Session], ends: dict[str, zenoh.Session]
) -> set[str]:
    tokens = [s.liveliness().declare_token(key_of(n, row.key)) for n, s in tryers.items()]

    def alive() -> set[str]:
        replies = ends["operator"].liveliness().get(f"bioimp/*/{row.key}", timeout=2.0)
        return {sender(str(r.ok.key_expr)) for r in replies if r.ok is not None}

    try:
        wait_until(lambda: row.allowed <= alive(), 20, f"{sorted(row.allowed)} tokens")
        threading.Event().wait(REFUSED_WAIT_S)  # give a refused token the chance to appear
        return alive()
    finally:
        for token in tokens:
            token.undeclare()


def probe_query(
    row: Row, tryers: dict[str, zenoh.Session], ends: dict[str, zenoh.Session]
) -> set[str]:
    seen = Seen()

    def on_query(query: zenoh.Query) -> None:
        seen.add(str(query.key_expr))
        query.reply(query.key_expr, b"ok")

    server = ends[first_allowed("declare_queryable", row.key)]
    queryable = server.declare_queryable(f"bioimp/*/{row.key}", on_query)
    try:

        def answered(name: str) -> bool:
            replies = tryers[name].get(key_of(name, row.key), timeout=2.0)
            return any(r.ok is not None for r in replies)

        assert row.allowed, "a query row needs someone allowed, to know the server is up"
        probe = sorted(row.allowed)[0]
        wait_until(lambda: answered(probe), 20, f"the {row.key} queryable to be reachable")
        got = {name for name in tryers if answered(name)}
        assert seen.get() == got, f"the server saw {seen.get()}, answered were {got}"
        return got
    finally:
        queryable.undeclare()


def probe_queryable(
    row: Row, tryers: dict[str, zenoh.Session], ends: dict[str, zenoh.Session]
) -> set[str]:
    def replier(name: str) -> Callable[[zenoh.Query], None]:
        return lambda query: query.reply(key_of(name, row.key), name.encode())

    queryables = [s.declare_queryable(key_of(n, row.key), replier(n)) for n, s in tryers.items()]
    asker = ends[first_allowed("query", row.key)]

    def served() -> set[str]:
        replies = asker.get(f"bioimp/*/{row.key}", timeout=2.0)
        return {sender(str(r.ok.key_expr)) for r in replies if r.ok is not None}

    try:
        wait_until(lambda: row.allowed <= served(), 20, f"{sorted(row.allowed)} queryables")
        threading.Event().wait(REFUSED_WAIT_S)
        return served()
    finally:
        for queryable in queryables:
            queryable.undeclare()


def probe_subscribe(
    row: Row, tryers: dict[str, zenoh.Session], ends: dict[str, zenoh.Session]
) -> set[str]:
    received = Seen()

    def receiver(name: str) -> Callable[[zenoh.Sample], None]:
        return lambda _sample: received.add_name(name)

    subs = [s.declare_subscriber(f"bioimp/*/{row.key}", receiver(n)) for n, s in tryers.items()]
    publisher = ends[first_allowed("put", "joint_state")]
    try:

        def delivered() -> bool:
            publisher.put(key_of("robot", "joint_state"), b"state")
            return row.allowed <= received.get()

        wait_until(delivered, 20, f"{sorted(row.allowed)} to receive")
        for _ in range(20):
            delivered()
        wait_until(delivered, 10, "the last sample")
        return received.get()
    finally:
        for sub in subs:
            sub.undeclare()


def probe_liveliness_query(
    row: Row, tryers: dict[str, zenoh.Session], ends: dict[str, zenoh.Session]
) -> set[str]:
    token = ends["controller"].liveliness().declare_token(key_of("controller", "health/controller"))
    try:

        def sees(name: str) -> bool:
            replies = tryers[name].liveliness().get(f"bioimp/*/{row.key}", timeout=2.0)
            return any(r.ok is not None for r in replies)

        wait_until(lambda: sees("controller"), 20, "the token to be seen")
        return {name for name in tryers if sees(name)}
    finally:
        token.undeclare()


Probe = Callable[[Row, dict[str, zenoh.Session], dict[str, zenoh.Session]], set[str]]
PROBES: dict[str, Probe] = {
    "put": probe_put,
    "liveliness_token": probe_token,
    "query": probe_query,
    "declare_queryable": probe_queryable,
    "declare_subscriber": probe_subscribe,
    "liveliness_query": probe_liveliness_query,
}


def test_the_table_covers_every_identity_and_message_kind() -> None:
    assert len(ROWS) >= 25, ROWS
    assert {r.message for r in ROWS} == set(PROBES)
    assert not any(r.no_cert for r in ROWS), "nothing is allowed without a certificate"
    assert not any(INTRUDER in r.allowed for r in ROWS), "an unknown common name gets nothing"


@pytest.mark.parametrize("row", ROWS, ids=[f"{r.message}:{r.key}" for r in ROWS])
def test_every_cell_of_the_acl_table(row: Row, sessions: Sessions) -> None:
    got = PROBES[row.message](row, *sessions)
    wrong = {
        column: ("got through" if COLUMNS[column] in got else "was refused")
        for column in COLUMNS
        if (COLUMNS[column] in got) != (COLUMNS[column] in row.allowed)
    }
    assert not wrong, f"{row.what} ({row.message} on {row.key}): {wrong}"


def test_refusals_are_in_the_routers_log(tls_router: tuple[str, Proc], sessions: Sessions) -> None:
    """Each refusal names the session (its zid) and what it tried; an unknown common name is
    logged as matching no subject."""
    _endpoint, router = tls_router
    tryers, _ends = sessions
    forger = tryers["recorder"]
    forger.put(key_of("recorder", "forged/joint_command"), b"forged")
    line = (
        rf"{forger.zid()}\b.*unauthorized to Put \(ingress\) on "
        r"bioimp/acl-recorder/forged/joint_command"
    )
    wait_until(lambda: re.search(line, router.output), 10, "the router to log the refused put")
    intruder = str(tryers[INTRUDER].zid())
    assert re.search(rf"{intruder}\b.*did not match any configured ACL subject", router.output)


@pytest.mark.parametrize("how", ["no certificate", "foreign CA"])
def test_sessions_without_a_trusted_certificate_cannot_connect(
    tls_router: tuple[str, Proc], pki: dict[str, Path], tmp_path: Path, how: str
) -> None:
    endpoint, router = tls_router
    config = json.loads((pki["foreign"] / "supervisor" / CONFIG).read_text())
    tls = config["transport"]["link"]["tls"]
    tls["root_ca_certificate"] = str(pki["ours"] / "supervisor" / "ca.pem")  # trusts the router
    if how == "no certificate":
        for field in ("connect_certificate", "connect_private_key", "enable_mtls"):
            del tls[field]
    path = tmp_path / "client.json5"
    path.write_text(json.dumps(config))
    with pytest.raises(ConnectionError):
        open_session(ServiceSettings(connect=[endpoint], zenoh_config=path), wait_s=0.5).close()
    if how == "no certificate":
        wait_until(lambda: "peer sent no certificates" in router.output, 10, "the router's log")
    # The same endpoint with a trusted supervisor certificate connects: the refusal above is
    # the certificate's, not the router's or the endpoint's.
    trusted = pki["ours"] / "supervisor" / CONFIG
    open_session(ServiceSettings(connect=[endpoint], zenoh_config=trusted), wait_s=3).close()
