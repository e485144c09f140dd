"""Reconciliation: bring the accepted record (the store) and the running controller and robot
side together after restarts or changes behind the supervisor's back; audit energy-tank
depletions; re-assert an engaged e-stop on a side that comes back.

One worker task per robot waits for its ``dirty`` event; each run holds the robot's
``write_lock`` so a reconciliation never interleaves with an operator's change.
"""

from __future__ import annotations

import asyncio
import logging
import time

from schemas import keys
from services.supervisor.estop import EStops
from services.supervisor.fleet import Fleet, RobotLink
from services.supervisor.gains import same_gains
from services.supervisor.settings import SupervisorSettings
from services.supervisor.sides import ENFORCING_SIDES, SELF, Sides, dump
from services.supervisor.store import Store

log = logging.getLogger("bioimp.supervisor")
RETRY_S = (0.2, 0.5, 1.0, 2.0)


class Reconciler:
    def __init__(
        self,
        settings: SupervisorSettings,
        fleet: Fleet,
        sides: Sides,
        store: Store,
        estops: EStops,
        loop: asyncio.AbstractEventLoop,
    ) -> None:
        self.settings = settings
        self.fleet = fleet
        self.sides = sides
        self.store = store
        self.estops = estops
        self._loop = loop
        self._dirty: dict[str, asyncio.Event] = {}
        self._depletions: dict[str, int] = {}
        """Per robot: the controller's tank_depletions at the last look."""
        self._workers: list[asyncio.Task[None]] = []

    # --- scheduling (on the event loop) -------------------------------------------------

    def on_new_link(self, link: RobotLink) -> None:
        dirty = self._dirty[link.robot] = asyncio.Event()
        self._workers.append(
            self._loop.create_task(self._worker(link, dirty), name=f"reconcile:{link.robot}")
        )

    def on_service_change(self, robot: str, service: str, alive: bool) -> None:
        link = self.fleet.links.get(robot)
        if not alive or service not in ENFORCING_SIDES or link is None:
            return
        self._dirty[robot].set()
        if link.latch().engaged:
            self.estops.reassert(link, service)

    def mark_dirty(self, robot: str) -> None:
        self._dirty[robot].set()

    def check_revisions(self) -> None:
        """Called each second: a status newer than our last write that disagrees with the
        accepted revisions means a restart or a change behind our back: reconcile."""
        for robot, link in self.fleet.links.items():
            gains = self.store.latest_gains(robot)
            limits = self.store.latest_limits(robot)
            ctrl, side = link.controller_status, link.robot_status
            stale = False
            if ctrl is not None and ctrl.stamp_ns > link.last_write_ns:
                stale |= gains is not None and ctrl.gains_revision != gains.revision
                stale |= limits is not None and ctrl.limits_revision != limits.revision
            if side is not None and side.stamp_ns > link.last_write_ns:
                stale |= limits is not None and side.limits_revision != limits.revision
            if stale and not link.write_lock.locked():
                self._dirty[robot].set()

    def check_tanks(self) -> None:
        """Called each second: a controller whose energy tank reached its floor since the last
        look (its status counts depletions) is audited, and e-stopped if so configured."""
        for robot, link in self.fleet.links.items():
            status = link.controller_status
            if status is None:
                continue
            seen = self._depletions.get(robot)
            self._depletions[robot] = status.tank_depletions
            if seen is None or status.tank_depletions <= seen:
                continue  # first look, none new, or a restarted controller counting afresh
            detail = (
                f"energy tank at its floor {status.tank_depletions - seen} time(s); level "
                f"{status.tank_level_j} J, gains revision {status.gains_revision}"
            )
            log.warning("%s: %s", robot, detail)
            self.store.audit(
                who=SELF,
                robot=robot,
                action="tank.depleted",
                before={"tank_depletions": seen},
                after={"tank_depletions": status.tank_depletions, "level_j": status.tank_level_j},
                result="depleted",
                detail=detail,
            )
            if self.settings.estop_on_tank_depleted and not link.latch().engaged:
                self.estops.engage(link, who=SELF, reason=f"energy tank depleted ({robot})")

    async def _worker(self, link: RobotLink, dirty: asyncio.Event) -> None:
        attempt = 0
        while True:
            await dirty.wait()
            dirty.clear()
            try:
                async with link.write_lock:
                    complete = await self.reconcile(link)
            except Exception:
                log.exception("reconciling %s failed", link.robot)
                complete = False
            alive = self.fleet.alive.get(link.robot, set())
            if complete or not alive.intersection(ENFORCING_SIDES):
                attempt = 0
                continue
            # A service's token can appear before its queryables: ask again shortly.
            await asyncio.sleep(RETRY_S[min(attempt, len(RETRY_S) - 1)])
            attempt += 1
            dirty.set()

    def close(self) -> None:
        for task in self._workers:
            task.cancel()

    # --- one reconciliation -------------------------------------------------------------

    async def reconcile(self, link: RobotLink) -> bool:
        """True when every live enforcing side answered."""
        alive = self.fleet.alive.get(link.robot, set())
        gains_done = await self._gains(link) if "controller" in alive else True
        limits_done = await self._limits(link, alive)
        return gains_done and limits_done

    async def _gains(self, link: RobotLink) -> bool:
        robot = link.robot
        current = await self.sides.controller_gains(link)
        if current is None:
            return False
        stored = self.store.latest_gains(robot)
        if stored is not None and same_gains(current, stored):
            return True
        if stored is None or current.revision >= stored.revision:
            # The controller is the truth: it kept running (or was changed by someone else).
            self.store.add_gains(robot, current, "reconcile")
            self.store.audit(
                who=SELF,
                robot=robot,
                action="gains.reconcile",
                before=dump(stored),
                after=dump(current),
                result="adopted",
                detail=f"controller at revision {current.revision}",
            )
            return True
        # The controller's revision went back: it restarted and lost the accepted gains.
        payload = stored.model_copy(
            update={"revision": current.revision, "expected_revision": current.revision}
        )
        acks, refusals = await self.sides.set("gains_restore", keys.gains(robot), payload)
        ack = acks.get("controller")
        if ack is None:
            error = refusals.get("controller")
            log.warning("restoring gains on %s failed: %s", robot, error or "no reply")
            if error is not None:
                self.store.audit(
                    who=SELF,
                    robot=robot,
                    action="gains.restore",
                    before=dump(current),
                    after=dump(stored),
                    result="refused",
                    detail=f"{error.error}: {error.detail}",
                )
                return True
            return False
        revision = ack.revision if ack.revision is not None else current.revision + 1
        restored = stored.model_copy(update={"revision": revision, "expected_revision": None})
        link.last_write_ns = time.time_ns()
        self.store.add_gains(robot, restored, "restore")
        self.store.audit(
            who=SELF,
            robot=robot,
            action="gains.restore",
            before=dump(current),
            after=dump(restored),
            result="restored",
            detail=f"controller restarted (revision {current.revision} < {stored.revision}); "
            f"re-applied accepted gains as revision {revision}",
        )
        log.info("restored gains on %s as revision %d", robot, revision)
        return True

    async def _limits(self, link: RobotLink, alive: set[str]) -> bool:
        robot = link.robot
        expected = [s for s in ENFORCING_SIDES if s in alive]
        if not expected:
            return True
        reports = await self.sides.limits(link)
        complete = all(s in reports for s in expected)
        stored = self.store.latest_limits(robot)
        if not reports:
            return complete
        values = list(reports.values())
        agree = all(v == values[0] for v in values)
        if stored is None:
            if agree and len(reports) == len(ENFORCING_SIDES):
                self.store.add_limits(robot, values[0], "reconcile")
                self.store.audit(
                    who=SELF,
                    robot=robot,
                    action="limits.reconcile",
                    before=None,
                    after=dump(values[0]),
                    result="adopted",
                    detail=f"both sides at revision {values[0].revision}",
                )
            return complete
        behind = [s for s, v in reports.items() if v != stored and v.revision < stored.revision]
        ahead = [s for s, v in reports.items() if v != stored and v.revision >= stored.revision]
        if ahead and not behind and agree and len(reports) == len(ENFORCING_SIDES):
            self.store.add_limits(robot, values[0], "reconcile")
            self.store.audit(
                who=SELF,
                robot=robot,
                action="limits.reconcile",
                before=dump(stored),
                after=dump(values[0]),
                result="adopted",
                detail=f"both sides at revision {values[0].revision}",
            )
            return complete
        if not behind and not ahead:
            return complete
        acks, refusals = await self.sides.set("limits_restore", keys.limits(robot), stored)
        for side in behind + ahead:
            ok = side in acks
            self.store.audit(
                who=SELF,
                robot=robot,
                action="limits.restore",
                before=dump(reports[side]),
                after=dump(stored),
                result="restored" if ok else "refused",
                detail=f"{side} side at revision {reports[side].revision}, accepted is "
                f"{stored.revision}"
                + ("" if ok else f": {refusals[side].detail if side in refusals else 'no reply'}"),
            )
        if acks:
            link.last_write_ns = time.time_ns()
        return complete and all(s in acks for s in behind + ahead)
