"""The supervisor: one node on the bus, one owner of robot links (``Fleet``), and the parts
that act on them — gains writes, limits writes, the e-stop, reconciliation — which the routers
call. Every part's bus queries run in worker threads (``Sides``); each robot's gains/limits
writes and reconciliations are serialised by its ``write_lock``.
"""

from __future__ import annotations

import asyncio
import time
from datetime import UTC, datetime

from bioimp.runtime import bus
from services.supervisor.estop import EStops
from services.supervisor.fleet import Fleet
from services.supervisor.gains import GainsWrites
from services.supervisor.limits import LimitsWrites
from services.supervisor.metrics import Metrics
from services.supervisor.models import AuditEntry
from services.supervisor.reconcile import Reconciler
from services.supervisor.settings import SupervisorSettings
from services.supervisor.sides import Sides
from services.supervisor.store import AuditRow, Store


def audit_entry(row: AuditRow) -> AuditEntry:
    return AuditEntry(
        id=row.id,
        at=datetime.fromtimestamp(row.at_ns / 1e9, UTC),
        who=row.who,
        robot=row.robot,
        action=row.action,
        before=row.before,
        after=row.after,
        result=row.result,
        detail=row.detail,
        applied=row.applied,
    )


class Supervisor:
    """Built on the event loop with the node it declares on; the node undeclares it all."""

    def __init__(
        self,
        settings: SupervisorSettings,
        node: bus.Node,
        store: Store,
        metrics: Metrics,
        loop: asyncio.AbstractEventLoop,
    ) -> None:
        self.settings = settings
        self.node = node
        self.store = store
        self.metrics = metrics
        self.rejects = bus.RejectCounter("supervisor")
        self.started_ns = time.time_ns()
        self.url = f"http://{settings.host}:{settings.port}"
        self.fleet = Fleet(node, loop, self.rejects, store)
        self.sides = sides = Sides(node.session, settings.ack_timeout_s, metrics)
        self.estop = EStops(sides, store)
        self.reconciler = Reconciler(settings, self.fleet, sides, store, self.estop, loop)
        self.gains = GainsWrites(sides, store)
        self.limits = LimitsWrites(sides, store, self.reconciler.mark_dirty)
        node.own("metrics of the fleet", metrics.watch(self.fleet, self.rejects))
        node.own("reconciliation", self.reconciler.close)
        self.fleet.watch(self.reconciler.on_service_change, self.reconciler.on_new_link)
        self.fleet.link(settings.robot, create=True)

    def audit_entries(
        self, *, limit: int, robot: str | None, before_id: int | None
    ) -> list[AuditEntry]:
        rows = self.store.audit_rows(limit=limit, robot=robot, before_id=before_id)
        return [audit_entry(r) for r in rows]
