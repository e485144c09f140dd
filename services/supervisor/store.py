"""SQLite in the state dir: accepted gains and limits by revision, the e-stop latch per
robot, and the audit log.

One connection shared by the event loop and worker threads behind a lock; every call is a
short transaction, so holding the lock never waits on the network. WAL with synchronous=FULL:
each write is fsynced before the call returns, so what the API acknowledged survives a kill -9
of the supervisor and a crash of the whole host (tests/faults/test_durability.py).
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from schemas.messages import Gains, SafetyLimits

DB_NAME = "supervisor.sqlite3"
SCHEMA = """
CREATE TABLE IF NOT EXISTS gains (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    robot TEXT NOT NULL,
    revision INTEGER NOT NULL,
    body TEXT NOT NULL,
    source TEXT NOT NULL,
    at_ns INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS limits (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    robot TEXT NOT NULL,
    revision INTEGER NOT NULL,
    body TEXT NOT NULL,
    source TEXT NOT NULL,
    at_ns INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS audit (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    at_ns INTEGER NOT NULL,
    who TEXT NOT NULL,
    robot TEXT NOT NULL,
    action TEXT NOT NULL,
    before TEXT,
    after TEXT,
    result TEXT NOT NULL,
    detail TEXT NOT NULL DEFAULT '',
    applied TEXT
);
CREATE TABLE IF NOT EXISTS estop (
    robot TEXT PRIMARY KEY,
    engaged INTEGER NOT NULL,
    reason TEXT NOT NULL,
    source TEXT NOT NULL,
    since_ns INTEGER
);
CREATE INDEX IF NOT EXISTS gains_by_robot ON gains (robot, id);
CREATE INDEX IF NOT EXISTS limits_by_robot ON limits (robot, id);
"""
Table = Literal["gains", "limits"]


@dataclass(frozen=True, slots=True)
class AuditRow:
    id: int
    at_ns: int
    who: str
    robot: str
    action: str
    before: Any
    after: Any
    result: str
    detail: str
    applied: Any = None


class Store:
    def __init__(self, state_dir: Path) -> None:
        state_dir.mkdir(parents=True, exist_ok=True)
        self.path = state_dir / DB_NAME
        self._lock = threading.Lock()
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.executescript(SCHEMA)
        columns = {row[1] for row in self._db.execute("PRAGMA table_info(audit)")}
        if "applied" not in columns:  # a state dir from before gains were smoothed
            self._db.execute("ALTER TABLE audit ADD COLUMN applied TEXT")

    def close(self) -> None:
        with self._lock:
            self._db.close()

    # --- accepted gains / limits ------------------------------------------------------

    def _add(self, table: Table, robot: str, revision: int, body: str, source: str) -> int:
        with self._lock:
            cur = self._db.execute(
                f"INSERT INTO {table} (robot, revision, body, source, at_ns) VALUES (?, ?, ?, ?, ?)",
                (robot, revision, body, source, time.time_ns()),
            )
            return int(cur.lastrowid or 0)

    def _latest(self, table: Table, robot: str) -> str | None:
        with self._lock:
            row = self._db.execute(
                f"SELECT body FROM {table} WHERE robot = ? ORDER BY id DESC LIMIT 1", (robot,)
            ).fetchone()
        return None if row is None else str(row[0])

    def add_gains(self, robot: str, gains: Gains, source: str) -> int:
        body = gains.model_copy(update={"expected_revision": None}).model_dump_json()
        return self._add("gains", robot, gains.revision, body, source)

    def latest_gains(self, robot: str) -> Gains | None:
        body = self._latest("gains", robot)
        return None if body is None else Gains.model_validate_json(body)

    def add_limits(self, robot: str, limits: SafetyLimits, source: str) -> int:
        return self._add("limits", robot, limits.revision, limits.model_dump_json(), source)

    def latest_limits(self, robot: str) -> SafetyLimits | None:
        body = self._latest("limits", robot)
        return None if body is None else SafetyLimits.model_validate_json(body)

    # --- e-stop latch -----------------------------------------------------------------

    def set_latch(
        self, robot: str, engaged: bool, reason: str, source: str, since_ns: int | None
    ) -> None:
        with self._lock:
            self._db.execute(
                "INSERT INTO estop (robot, engaged, reason, source, since_ns) VALUES (?, ?, ?, ?, ?)"
                " ON CONFLICT(robot) DO UPDATE SET engaged = excluded.engaged, reason = "
                "excluded.reason, source = excluded.source, since_ns = excluded.since_ns",
                (robot, int(engaged), reason, source, since_ns),
            )

    def latch(self, robot: str) -> tuple[bool, str, str, int | None] | None:
        """(engaged, reason, source, since_ns) as last set, None for a robot never latched."""
        with self._lock:
            row = self._db.execute(
                "SELECT engaged, reason, source, since_ns FROM estop WHERE robot = ?", (robot,)
            ).fetchone()
        return None if row is None else (bool(row[0]), str(row[1]), str(row[2]), row[3])

    # --- audit ------------------------------------------------------------------------

    def audit(
        self,
        *,
        who: str,
        robot: str,
        action: str,
        before: Any,
        after: Any,
        result: str,
        detail: str = "",
        applied: Any = None,
    ) -> int:
        with self._lock:
            cur = self._db.execute(
                "INSERT INTO audit (at_ns, who, robot, action, before, after, result, detail, "
                "applied) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    time.time_ns(),
                    who,
                    robot,
                    action,
                    None if before is None else json.dumps(before),
                    None if after is None else json.dumps(after),
                    result,
                    detail,
                    None if applied is None else json.dumps(applied),
                ),
            )
            return int(cur.lastrowid or 0)

    def audit_rows(
        self, *, limit: int = 100, robot: str | None = None, before_id: int | None = None
    ) -> list[AuditRow]:
        """Newest first."""
        where: list[str] = []
        args: list[object] = []
        if robot is not None:
            where.append("robot = ?")
            args.append(robot)
        if before_id is not None:
            where.append("id < ?")
            args.append(before_id)
        sql = (
            "SELECT id, at_ns, who, robot, action, before, after, result, detail, applied "
            "FROM audit"
        )
        if where:
            sql += " WHERE " + " AND ".join(where)
        sql += " ORDER BY id DESC LIMIT ?"
        with self._lock:
            rows = self._db.execute(sql, (*args, limit)).fetchall()
        return [
            AuditRow(
                id=r[0],
                at_ns=r[1],
                who=r[2],
                robot=r[3],
                action=r[4],
                before=None if r[5] is None else json.loads(r[5]),
                after=None if r[6] is None else json.loads(r[6]),
                result=r[7],
                detail=r[8],
                applied=None if r[9] is None else json.loads(r[9]),
            )
            for r in rows
        ]

    def audit_count(self) -> int:
        with self._lock:
            return int(self._db.execute("SELECT COUNT(*) FROM audit").fetchone()[0])
