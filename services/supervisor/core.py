"""What the supervisor does: validated writes acknowledged by the processes that enforce them,
the e-stop, and reconciliation with the controller and robot side after restarts.

Routers stay thin and call these. Every Zenoh query runs in a worker thread (they block up to
``ack_timeout_s``); each robot's gains/limits writes and reconciliations are serialised by its
``write_lock`` so a reconciliation never interleaves with an operator's change.
"""

from __future__ import annotations

import asyncio
import logging
import re
import time
from collections import Counter
from collections.abc import Iterable, Sequence
from datetime import UTC, datetime
from typing import Any, TypeVar

import zenoh
from pydantic import BaseModel, ValidationError

from bioimp.runtime import bus
from schemas import keys
from schemas.messages import Ack, ErrorReply, EStop, EStopReport, Gains, LimitsReport, SafetyLimits
from schemas.stability import damping_refusal
from services.supervisor.fleet import Fleet, Latch, RobotLink
from services.supervisor.models import (
    ApiError,
    AuditEntry,
    EStopEngaged,
    EStopLatch,
    EStopReset,
    EStopView,
    FieldError,
    GainsApplied,
    GainsPatch,
    LimitsApplied,
    LimitsView,
)
from services.supervisor.settings import SupervisorSettings
from services.supervisor.store import AuditRow, Store

log = logging.getLogger("bioimp.supervisor")
M = TypeVar("M", bound=BaseModel)
ENFORCING_SIDES = ("controller", "robot")
SELF = "supervisor"
"""``who`` of the supervisor's own reconciliation in the audit log."""
RETRY_S = (0.2, 0.5, 1.0, 2.0)


class Problem(Exception):
    """An error answer: becomes an ``ApiError`` response with ``status``."""

    def __init__(
        self,
        status: int,
        error: str,
        detail: str,
        *,
        fields: Sequence[FieldError] = (),
        sides: dict[str, str] | None = None,
        current_revision: int | None = None,
        headers: dict[str, str] | None = None,
    ) -> None:
        super().__init__(detail)
        self.status = status
        self.headers = headers
        self.body = ApiError.model_validate(
            {
                "error": error,
                "detail": detail,
                "fields": list(fields),
                "sides": sides or {},
                "current_revision": current_revision,
            }
        )


_FIELD_IN_MESSAGE = re.compile(r"^([a-z_]+)(?:\[(\d+)\])?\W")


def field_errors(errors: Iterable[Any], skip: int = 0) -> list[FieldError]:
    """Pydantic errors as ``FieldError``s; model-level errors name their field in the message."""
    out = []
    for err in errors:
        loc = [str(p) for p in err["loc"][skip:]]
        if loc[:1] == ["body"]:  # FastAPI's marker for the request body
            loc = loc[1:]
        message = str(err["msg"]).removeprefix("Value error, ")
        if not loc and (m := _FIELD_IN_MESSAGE.match(message)):
            loc = [m.group(1)] + ([m.group(2)] if m.group(2) else [])
        out.append(
            FieldError(field=".".join(loc) or "(body)", message=message, type=str(err["type"]))
        )
    return out


def validation_problem(exc: ValidationError) -> Problem:
    fields = field_errors(exc.errors(include_url=False))
    return Problem(422, "validation", f"{len(fields)} invalid field(s)", fields=fields)


def dump(model: BaseModel | None) -> Any:
    return None if model is None else model.model_dump(mode="json", exclude={"expected_revision"})


def same_gains(a: Gains, b: Gains) -> bool:
    return dump(a) == dump(b)


def merge_gains(current: Gains, patch: GainsPatch) -> Gains:
    data = current.model_dump(exclude={"expected_revision"})
    data.update(patch.model_dump(include=patch.model_fields_set))
    try:
        return Gains.model_validate(data)
    except ValidationError as exc:
        raise validation_problem(exc) from None


def latch_view(latch: Latch) -> EStopLatch:
    since = None if latch.since_ns is None else datetime.fromtimestamp(latch.since_ns / 1e9, UTC)
    return EStopLatch(engaged=latch.engaged, reason=latch.reason, source=latch.source, since=since)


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


class Metrics:
    def __init__(self) -> None:
        self.requests: Counter[tuple[str, str, int]] = Counter()
        self.replies: Counter[tuple[str, str, str]] = Counter()
        self.stream_clients = 0
        self.frames_sent = 0

    def reply(self, what: str, side: str, result: str) -> None:
        self.replies[(what, side, result)] += 1


class Supervisor:
    def __init__(
        self,
        settings: SupervisorSettings,
        session: zenoh.Session,
        store: Store,
        loop: asyncio.AbstractEventLoop,
    ) -> None:
        self.settings = settings
        self.session = session
        self.store = store
        self.metrics = Metrics()
        self.rejects = bus.RejectCounter("supervisor")
        self.started_ns = time.time_ns()
        self.url = f"http://{settings.host}:{settings.port}"
        self._loop = loop
        self._dirty: dict[str, asyncio.Event] = {}
        self._depletions: dict[str, int] = {}
        """Per robot: the controller's tank_depletions at the last look."""
        self._workers: list[asyncio.Task[None]] = []
        self.fleet = Fleet(
            session, loop, self.rejects, self._on_service_change, self._on_new_link, store
        )
        self.link(settings.robot, create=True)

    # --- links and reconciliation scheduling ------------------------------------------

    def link(self, robot: str, *, create: bool = False) -> RobotLink | None:
        """The robot's link; ``create`` only on the event loop (routes that create are async)."""
        return self.fleet.link(robot, create=create)

    def require_link(self, robot: str, *, create: bool = False) -> RobotLink:
        found = self.link(robot, create=create)
        if found is None:
            raise Problem(404, "not_found", f"robot {robot!r} has not been seen on the bus")
        return found

    def _on_new_link(self, link: RobotLink) -> None:
        dirty = self._dirty[link.robot] = asyncio.Event()
        self._workers.append(
            self._loop.create_task(
                self._reconcile_worker(link, dirty), name=f"reconcile:{link.robot}"
            )
        )

    def _on_service_change(self, robot: str, service: str, alive: bool) -> None:
        link = self.fleet.links.get(robot)
        if not alive or service not in ENFORCING_SIDES or link is None:
            return
        self._dirty[robot].set()
        if link.latch().engaged:
            self._reassert_estop(link, service)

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
                self.engage_estop(link, who=SELF, reason=f"energy tank depleted ({robot})")

    async def _reconcile_worker(self, link: RobotLink, dirty: asyncio.Event) -> None:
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
        self.fleet.close()

    # --- bus queries ------------------------------------------------------------------

    async def _query(
        self, key: str, model: type[M], payload: BaseModel | None = None
    ) -> list[bus.QueryReply[M]]:
        return await asyncio.to_thread(
            bus.query, self.session, key, model, payload, self.settings.ack_timeout_s
        )

    async def controller_gains(self, link: RobotLink) -> Gains | None:
        replies = await self._query(keys.gains(link.robot), Gains)
        return next((r.value for r in replies if r.value is not None), None)

    async def read_gains(self, link: RobotLink) -> Gains:
        gains = await self.controller_gains(link)
        if gains is None:
            raise Problem(
                503,
                "unavailable",
                f"the controller of {link.robot} did not answer within "
                f"{self.settings.ack_timeout_s} s",
                sides={"controller": "no reply"},
            )
        return gains

    async def side_limits(self, link: RobotLink) -> dict[str, SafetyLimits]:
        replies = await self._query(keys.limits(link.robot), LimitsReport)
        return {
            r.value.side: r.value.limits
            for r in replies
            if r.value is not None and r.value.side in ENFORCING_SIDES
        }

    async def side_estops(self, link: RobotLink) -> dict[str, EStopReport]:
        replies = await self._query(keys.estop(link.robot), EStopReport)
        return {r.value.side: r.value for r in replies if r.value is not None}

    def _acks(
        self, what: str, replies: list[bus.QueryReply[Ack]]
    ) -> tuple[dict[str, Ack], dict[str, ErrorReply]]:
        acks: dict[str, Ack] = {}
        refusals: dict[str, ErrorReply] = {}
        for reply in replies:
            if reply.value is not None:
                acks[reply.value.side] = reply.value
                self.metrics.reply(what, reply.value.side, "ack")
            elif reply.error is not None and reply.error.side is None:
                # Not a refusal by a contract side (those name themselves): Zenoh's own
                # error reply, e.g. a timeout. The side counts as not having answered.
                log.warning("%s: error reply from the bus: %s", what, reply.error.detail[:200])
                self.metrics.reply(what, "unknown", "bus_error")
            elif reply.error is not None and reply.error.side is not None:
                refusals[reply.error.side] = reply.error
                self.metrics.reply(what, reply.error.side, reply.error.error)
        return acks, refusals

    # --- gains ------------------------------------------------------------------------

    async def write_gains(
        self,
        link: RobotLink,
        *,
        who: str,
        action: str,
        new: Gains | GainsPatch,
        if_match: int | None,
    ) -> GainsApplied:
        async with link.write_lock:
            current = await self.read_gains(link)
            is_patch = isinstance(new, GainsPatch)
            target = merge_gains(current, new) if isinstance(new, GainsPatch) else new
            expected = if_match if if_match is not None or not is_patch else current.revision
            audit: dict[str, Any] = {
                "who": who,
                "robot": link.robot,
                "action": action,
                "before": dump(current),
            }
            if if_match is not None and if_match != current.revision:
                self.store.audit(
                    **audit, after=dump(target), result="refused", detail="If-Match mismatch"
                )
                raise Problem(
                    409,
                    "revision_conflict",
                    f"If-Match {if_match} but the controller is at revision {current.revision}",
                    current_revision=current.revision,
                )
            unstable = self._unstable(link, target)
            if unstable is not None:
                self.store.audit(
                    **audit, after=dump(target), result="validation", detail=unstable.body.detail
                )
                raise unstable
            payload = target.model_copy(
                update={"revision": current.revision, "expected_revision": expected}
            )
            replies = await self._query(keys.gains(link.robot), Ack, payload)
            acks, refusals = self._acks("gains", replies)
            ack = acks.get("controller")
            if ack is None:
                problem = self._gains_refusal(link, refusals.get("controller"), current.revision)
                self.store.audit(
                    **audit,
                    after=dump(target),
                    result=problem.body.error,
                    detail=problem.body.detail,
                )
                raise problem
            revision = ack.revision if ack.revision is not None else current.revision + 1
            applied = target.model_copy(update={"revision": revision, "expected_revision": None})
            link.last_write_ns = time.time_ns()
            # Stored as the controller keeps them: immediate is a property of this change only.
            self.store.add_gains(
                link.robot, applied.model_copy(update={"immediate": False}), action
            )
            audit_id = self.store.audit(
                **audit,
                after=dump(applied),
                result="applied",
                detail=f"revision {revision} from state seq {ack.applied_at_state_seq}",
                applied=dump(ack.gains_applied),
            )
            return GainsApplied(
                revision=revision,
                applied_at_state_seq=ack.applied_at_state_seq,
                gains=applied,
                gains_applied=ack.gains_applied,
                audit_id=audit_id,
            )

    def _unstable(self, link: RobotLink, target: Gains) -> Problem | None:
        """The stability guard at the controller's rate (from its last status; none yet: the
        controller's own guard still holds), along the way from the gains it applies."""
        status = link.controller_status
        if status is None:
            return None
        applied = status.gains_applied
        start = None if target.immediate or applied is None else (applied.eta, applied.k_max)
        refusal = damping_refusal(target.eta, target.k_max, status.period_s, start)
        if refusal is None:
            return None
        field, detail = refusal
        return Problem(
            422,
            "validation",
            detail,
            fields=[FieldError(field=field, message=detail, type="unstable")],
        )

    def _gains_refusal(self, link: RobotLink, error: ErrorReply | None, revision: int) -> Problem:
        if error is None:
            return Problem(
                503,
                "unavailable",
                f"the controller of {link.robot} did not acknowledge within "
                f"{self.settings.ack_timeout_s} s; nothing was recorded",
                sides={"controller": "no reply"},
            )
        sides = {"controller": f"refused: {error.error}"}
        if error.error == "revision_conflict":
            return Problem(
                409, "revision_conflict", error.detail, sides=sides, current_revision=revision
            )
        if error.error == "unstable":
            field = FieldError(field=error.field or "eta", message=error.detail, type="unstable")
            return Problem(422, "validation", error.detail, sides=sides, fields=[field])
        if error.error == "validation":
            fields = [
                FieldError(field=f, message=error.detail, type="controller")
                for f in _fields_named(error.detail)
            ]
            return Problem(422, "validation", error.detail, sides=sides, fields=fields)
        return Problem(503, "refused", error.detail, sides=sides)

    # --- limits -----------------------------------------------------------------------

    async def read_limits(self, link: RobotLink) -> LimitsView:
        sides = await self.side_limits(link)
        values = [sides.get(s) for s in ENFORCING_SIDES]
        return LimitsView(
            accepted=self.store.latest_limits(link.robot),
            sides=dict(zip(ENFORCING_SIDES, values, strict=True)),
            consistent=all(values) and values[0] == values[1],
        )

    async def write_limits(
        self, link: RobotLink, *, who: str, limits: SafetyLimits
    ) -> LimitsApplied:
        async with link.write_lock:
            before = await self.side_limits(link)
            audit: dict[str, Any] = {
                "who": who,
                "robot": link.robot,
                "action": "limits.put",
                "before": {s: dump(v) for s, v in before.items()},
            }
            missing = [s for s in ENFORCING_SIDES if s not in before]
            if missing:
                sides = {s: ("no reply" if s in missing else "unchanged") for s in ENFORCING_SIDES}
                detail = f"{' and '.join(missing)} did not answer; nothing was sent"
                self.store.audit(**audit, after=dump(limits), result="unavailable", detail=detail)
                raise Problem(503, "unavailable", detail, sides=sides)
            stored = self.store.latest_limits(link.robot)
            known = [v.revision for v in before.values()] + ([stored.revision] if stored else [])
            proposal = limits.model_copy(update={"revision": max(known) + 1})
            acks, refusals = self._acks(
                "limits", await self._query(keys.limits(link.robot), Ack, proposal)
            )
            if all(s in acks for s in ENFORCING_SIDES):
                link.last_write_ns = time.time_ns()
                self.store.add_limits(link.robot, proposal, "limits.put")
                audit_id = self.store.audit(
                    **audit,
                    after=dump(proposal),
                    result="applied",
                    detail=f"revision {proposal.revision} acknowledged by controller and robot",
                )
                return LimitsApplied(
                    revision=proposal.revision, acks=acks, limits=proposal, audit_id=audit_id
                )
            problem, result = await self._limits_partial(link, before, acks, refusals)
            self.store.audit(
                **audit, after=dump(proposal), result=result, detail=problem.body.detail
            )
            raise problem

    async def _limits_partial(
        self,
        link: RobotLink,
        before: dict[str, SafetyLimits],
        acks: dict[str, Ack],
        refusals: dict[str, ErrorReply],
    ) -> tuple[Problem, str]:
        """The answer to a limits write some side did not apply, after rolling back the sides
        that did; and the audit result (``rolled_back``, ``rollback_failed`` or the error)."""
        sides: dict[str, str] = {}
        for side in ENFORCING_SIDES:
            if side in refusals:
                sides[side] = f"refused: {refusals[side].error}: {refusals[side].detail}"
            elif side not in acks:
                sides[side] = "no reply"
        stuck: list[str] = []
        for side in acks:
            # Both sides serve one key, so the old limits reach both: the failed side had
            # the same ones (it never applied the new), so re-applying them is harmless.
            rollback, _ = self._acks(
                "limits_rollback", await self._query(keys.limits(link.robot), Ack, before[side])
            )
            sides[side] = "acked, rolled back" if side in rollback else "acked, ROLLBACK FAILED"
            if side not in rollback:
                stuck.append(side)
        failed = [s for s in ENFORCING_SIDES if s not in acks]
        detail = f"{' and '.join(failed)} did not apply the limits"
        if rolled := [s for s in acks if s not in stuck]:
            detail += f"; {' and '.join(rolled)} rolled back to its previous limits"
        if stuck:
            # The sides now disagree: reconcile as soon as this write lets go of the lock.
            detail += f"; {' and '.join(stuck)} did not acknowledge the rollback and may run "
            detail += "the new limits until reconciliation restores the accepted ones"
            self._dirty[link.robot].set()
        problem = _limits_problem(failed, sides, refusals, detail, partial=bool(acks))
        if not acks:
            return problem, problem.body.error
        return problem, "rollback_failed" if stuck else "rolled_back"

    # --- e-stop -----------------------------------------------------------------------

    def _publish_estop(self, link: RobotLink, reason: str, source: str) -> EStop:
        msg = EStop(
            seq=link.estop_publisher.next_seq(),
            stamp_ns=time.time_ns(),
            engaged=True,
            reason=reason,
            source=source,
        )
        link.estop_publisher.put(msg)
        link.set_latch(True, msg.reason, msg.source)
        return msg

    def engage_estop(self, link: RobotLink, *, who: str, reason: str) -> EStopEngaged:
        """On the event loop: serialises the publisher's seq and the latch's transitions."""
        before = latch_view(link.latch()).model_dump(mode="json")
        reason = reason or "e-stop from the supervisor"
        msg = self._publish_estop(link, reason, f"supervisor:{who}"[:64])
        audit_id = self.store.audit(
            who=who,
            robot=link.robot,
            action="estop.engage",
            before=before,
            after={"engaged": True, "reason": reason},
            result="engaged",
        )
        return EStopEngaged(seq=msg.seq, stamp_ns=msg.stamp_ns, audit_id=audit_id)

    def _reassert_estop(self, link: RobotLink, service: str) -> None:
        """A controller or robot side appeared while latched: bind it even if its own startup
        query went unanswered (the latch's reason and source, so it reports the operator's)."""
        latch = link.latch()
        self._publish_estop(link, latch.reason, latch.source)
        log.warning("%s of %s appeared under an engaged e-stop: sent again", service, link.robot)
        self.store.audit(
            who=SELF,
            robot=link.robot,
            action="estop.reassert",
            before=latch_view(latch).model_dump(mode="json"),
            after={"engaged": True, "reason": latch.reason},
            result="engaged",
            detail=f"{service} appeared while the e-stop was engaged",
        )

    async def reset_estop(self, link: RobotLink, *, who: str, reason: str) -> EStopReset:
        before = latch_view(link.latch()).model_dump(mode="json")
        engagements = link.engagements
        msg = EStop(
            seq=link.estop_publisher.next_seq(),
            stamp_ns=time.time_ns(),
            engaged=False,
            reason=reason or "reset from the supervisor",
            source=f"supervisor:{who}"[:64],
        )
        acks, refusals = self._acks(
            "estop_reset", await self._query(keys.estop_reset(link.robot), Ack, msg)
        )
        audit: dict[str, Any] = {
            "who": who,
            "robot": link.robot,
            "action": "estop.reset",
            "before": before,
        }
        failed = [s for s in ENFORCING_SIDES if s not in acks]
        if link.engagements != engagements:
            # Someone engaged while the reset was on its way: that engage must win, wherever
            # it arrived first.
            sides = {s: "acked" for s in acks}
            detail = "the e-stop was engaged during the reset; e-stop engaged again"
            self._publish_estop(link, detail, SELF)
            self.store.audit(**audit, after={"engaged": True}, result="refused", detail=detail)
            raise Problem(409, "refused", detail, sides=sides)
        if not failed:
            link.set_latch(False, msg.reason, msg.source)
            audit_id = self.store.audit(**audit, after={"engaged": False}, result="reset")
            return EStopReset(acks=acks, audit_id=audit_id)
        sides = {s: "acked" for s in acks}
        for s in failed:
            sides[s] = f"refused: {refusals[s].detail}" if s in refusals else "no reply"
        # Never leave one side running and the other stopped: engage everything again.
        detail = f"{' and '.join(failed)} did not acknowledge the reset; e-stop engaged again"
        self.engage_estop(link, who=SELF, reason=f"reset incomplete: {detail}"[:200])
        self.store.audit(**audit, after={"engaged": True}, result="refused", detail=detail)
        status = 503 if any(s not in refusals for s in failed) else 409
        raise Problem(status, "unavailable" if status == 503 else "refused", detail, sides=sides)

    async def estop_view(self, link: RobotLink) -> EStopView:
        reports = await self.side_estops(link)
        return EStopView(
            supervisor=latch_view(link.latch()),
            sides={s: reports.get(s) for s in ENFORCING_SIDES},
        )

    # --- reconciliation ---------------------------------------------------------------

    async def reconcile(self, link: RobotLink) -> bool:
        """Bring the accepted record and the running processes together; True when every
        live enforcing side answered."""
        alive = self.fleet.alive.get(link.robot, set())
        gains_done = await self._reconcile_gains(link) if "controller" in alive else True
        limits_done = await self._reconcile_limits(link, alive)
        return gains_done and limits_done

    async def _reconcile_gains(self, link: RobotLink) -> bool:
        robot = link.robot
        current = await self.controller_gains(link)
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
        acks, refusals = self._acks(
            "gains_restore", await self._query(keys.gains(robot), Ack, payload)
        )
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

    async def _reconcile_limits(self, link: RobotLink, alive: set[str]) -> bool:
        robot = link.robot
        expected = [s for s in ENFORCING_SIDES if s in alive]
        if not expected:
            return True
        reports = await self.side_limits(link)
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
        acks, refusals = self._acks(
            "limits_restore", await self._query(keys.limits(robot), Ack, stored)
        )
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

    # --- audit ------------------------------------------------------------------------

    def audit_entries(
        self, *, limit: int, robot: str | None, before_id: int | None
    ) -> list[AuditEntry]:
        rows = self.store.audit_rows(limit=limit, robot=robot, before_id=before_id)
        return [audit_entry(r) for r in rows]


def _limits_problem(
    failed: list[str],
    sides: dict[str, str],
    refusals: dict[str, ErrorReply],
    detail: str,
    *,
    partial: bool,
) -> Problem:
    if any(sides[s] == "no reply" for s in failed):
        return Problem(503, "partial_ack" if partial else "unavailable", detail, sides=sides)
    if all(refusals[s].error == "validation" for s in failed):
        fields = [
            FieldError(field=f, message=refusals[s].detail, type=s)
            for s in failed
            for f in _fields_named(refusals[s].detail)
        ]
        return Problem(422, "validation", detail, sides=sides, fields=fields)
    return Problem(409, "refused", detail, sides=sides)


def _fields_named(detail: str) -> list[str]:
    """Field names a refusal's detail mentions (``k_max[0]=...: ...`` → ``k_max``)."""
    names = {m.group(1) for m in re.finditer(r"\b([a-z_]+)(?:\[\d+\])?[=:]", detail)}
    known = set(Gains.model_fields) | set(SafetyLimits.model_fields)
    return sorted(names & known) or ["(body)"]
