"""kill -9 the supervisor in the middle of its writes: the database is whole, every change it
acknowledged is in it, and the e-stop latch comes back engaged; then kill -9 every service of
the host at once: the latch binds them all again and the last accepted gains come back.

A client PATCHes the gains back to back (each an HTTP request, a Zenoh set acknowledged by the
controller, then SQLite writes) while an e-stop is engaged over HTTP; the supervisor is killed
while the next PATCH is in flight. The database is then opened as the restarted supervisor
would find it.
"""

from __future__ import annotations

import json
import sqlite3
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import pytest

from services.supervisor.store import DB_NAME
from tests.faults.stack import ROBOT, Stack
from tests.support import Proc, wait_until

BETAS = ([4.0, 2.5, 0.6, 0.2, 0.2, 0.24, 0.75], [3.5, 2.0, 0.5, 0.2, 0.2, 0.2, 0.7])
REASON = "durability test"


@pytest.fixture
def stack(procs: Callable[..., Proc], tmp_path: Path) -> Iterator[Stack]:
    yield Stack(procs, tmp_path)


def test_a_kill_mid_write_loses_nothing_acknowledged(stack: Stack) -> None:
    observer = stack.start_all()
    acked: list[int] = []
    in_flight = threading.Event()
    stop = threading.Event()

    def write_gains() -> None:
        with stack.http() as api:
            for i in range(100_000):
                if stop.is_set():
                    return
                in_flight.set()
                try:
                    reply = api.patch(f"/robots/{ROBOT}/gains", json={"beta": BETAS[i % 2]})
                except httpx.HTTPError:
                    return  # killed with this request in flight
                if reply.status_code == 200:
                    acked.append(int(reply.json()["revision"]))

    writer = threading.Thread(target=write_gains, name="writer")
    writer.start()
    try:
        wait_until(lambda: len(acked) >= 5, 60, "five acknowledged gains writes")
        with stack.http() as api:
            engaged = api.post(f"/robots/{ROBOT}/estop", json={"reason": REASON})
            assert engaged.status_code == 200, engaged.text
        seen = len(acked)
        wait_until(lambda: len(acked) >= seen + 3, 60, "writes going on under the e-stop")
        in_flight.clear()
        wait_until(in_flight.is_set, 10, "the next write to be sent")
        stack.kill("supervisor")
    finally:
        stop.set()
        writer.join(timeout=30)
    assert not writer.is_alive()

    db = sqlite3.connect(stack.state_dir / DB_NAME)
    try:
        assert db.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
        stored = {
            row[0] for row in db.execute("SELECT revision FROM gains WHERE robot = ?", (ROBOT,))
        }
        missing = sorted(set(acked) - stored)
        assert not missing, f"acknowledged gains revisions not on disk: {missing}"
        latch = db.execute("SELECT engaged, reason FROM estop WHERE robot = ?", (ROBOT,)).fetchone()
        assert latch == (1, REASON), latch
        engage_audited = db.execute(
            "SELECT COUNT(*) FROM audit WHERE action = 'estop.engage' AND result = 'engaged'"
        ).fetchone()[0]
        assert engage_audited == 1
    finally:
        db.close()

    # The restarted supervisor reports the latch it had, and the gains it last accepted.
    stack.supervisor()
    with stack.http() as api:
        view = api.get(f"/robots/{ROBOT}/estop").json()
        assert view["supervisor"]["engaged"] and view["supervisor"]["reason"] == REASON, view
        gains = wait_until(
            lambda: (r := api.get(f"/robots/{ROBOT}/gains")).status_code == 200 and r.json(),
            30,
            "the controller's gains through the restarted supervisor",
        )
        assert gains["revision"] >= max(acked), (gains["revision"], acked[-3:])

    # Then the whole host's services at once: kill -9 all, start all again. The latch binds
    # the restarted sides, and the restarted controller (back at its preset, revision 0) gets
    # the last accepted gains back.
    last = last_accepted_beta(stack.state_dir / DB_NAME)
    for name in ("sim", "controller", "supervisor", "router"):
        stack.kill(name)
    stack.router()
    stack.supervisor()
    stack.controller()
    stack.sim()
    with stack.http() as api:

        def sides_engaged() -> bool:
            view = api.get(f"/robots/{ROBOT}/estop").json()
            sides = view["sides"]
            return view["supervisor"]["engaged"] and all(
                sides.get(s) and sides[s]["engaged"] for s in ("controller", "robot")
            )

        wait_until(sides_engaged, 60, "the restarted sides to come up under the kept latch")
        wait_until(
            lambda: (g := observer.controller_gains()) is not None and g.beta == last,
            60,
            "the restarted controller to get the last accepted gains back",
        )
        reset = api.post(f"/robots/{ROBOT}/estop/reset", json={"reason": "done"})
        assert reset.status_code == 200, reset.text
    stack.assert_alive("router", "sim", "controller", "supervisor")
    observer.close()


def last_accepted_beta(db_path: Path) -> list[float]:
    db = sqlite3.connect(db_path)
    try:
        body = db.execute(
            "SELECT body FROM gains WHERE robot = ? ORDER BY id DESC LIMIT 1", (ROBOT,)
        ).fetchone()[0]
    finally:
        db.close()
    return list(json.loads(body)["beta"])
