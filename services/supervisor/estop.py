"""The e-stop: engaging publishes at once and latches here; a reset needs both enforcing sides'
acks, else everything is engaged again (never one side running while the other is stopped)."""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Iterable
from datetime import UTC, datetime
from typing import Any

from schemas import keys
from schemas.messages import Ack, ErrorReply, EStop
from services.supervisor.errors import Problem
from services.supervisor.fleet import Latch, RobotLink
from services.supervisor.models import (
    EStopAllEngaged,
    EStopAllEntry,
    EStopEngaged,
    EStopLatch,
    EStopReset,
    EStopView,
)
from services.supervisor.sides import ENFORCING_SIDES, SELF, Sides
from services.supervisor.store import Store

log = logging.getLogger("bioimp.supervisor")


def latch_view(latch: Latch) -> EStopLatch:
    since = None if latch.since_ns is None else datetime.fromtimestamp(latch.since_ns / 1e9, UTC)
    return EStopLatch(engaged=latch.engaged, reason=latch.reason, source=latch.source, since=since)


def side_answer(side: str, acks: dict[str, Ack], refusals: dict[str, ErrorReply]) -> str:
    if side in acks:
        return "acked"
    return f"refused: {refusals[side].detail}" if side in refusals else "no reply"


class EStops:
    """Engages run on the event loop: that serialises the publisher's seq and the latch."""

    def __init__(self, sides: Sides, store: Store) -> None:
        self.sides = sides
        self.store = store

    def _publish(self, link: RobotLink, reason: str, source: str) -> EStop:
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

    def engage(self, link: RobotLink, *, who: str, reason: str) -> EStopEngaged:
        before = latch_view(link.latch()).model_dump(mode="json")
        reason = reason or "e-stop from the supervisor"
        msg = self._publish(link, reason, f"supervisor:{who}"[:64])
        audit_id = self.store.audit(
            who=who,
            robot=link.robot,
            action="estop.engage",
            before=before,
            after={"engaged": True, "reason": reason},
            result="engaged",
        )
        return EStopEngaged(seq=msg.seq, stamp_ns=msg.stamp_ns, audit_id=audit_id)

    async def engage_all(
        self, links: Iterable[RobotLink], *, who: str, reason: str
    ) -> EStopAllEngaged:
        """Engage every robot at once (published and latched before any wait), then ask each
        robot's sides to acknowledge, all robots in parallel: one that does not answer is
        reported and stays engaged here, and delays the others' reply by one ack timeout."""
        reason = reason or "e-stop of every robot from the supervisor"
        source = f"supervisor:{who}"[:64]
        sent = [
            (link, latch_view(link.latch()), self._publish(link, reason, source)) for link in links
        ]
        replies = await asyncio.gather(
            *(self.sides.set("estop_engage", keys.estop(link.robot), msg) for link, _, msg in sent)
        )
        robots = {}
        for (link, before, msg), (acks, refusals) in zip(sent, replies, strict=True):
            sides = {s: side_answer(s, acks, refusals) for s in ENFORCING_SIDES}
            audit_id = self.store.audit(
                who=who,
                robot=link.robot,
                action="estop.engage_all",
                before=before.model_dump(mode="json"),
                after={"engaged": True, "reason": reason},
                result="engaged",
                detail="; ".join(f"{s}: {answer}" for s, answer in sides.items()),
            )
            robots[link.robot] = EStopAllEntry(
                seq=msg.seq,
                audit_id=audit_id,
                sides=sides,
                acknowledged=all(s in acks for s in ENFORCING_SIDES),
            )
        return EStopAllEngaged(robots=robots)

    def reassert(self, link: RobotLink, service: str) -> None:
        """A controller or robot side appeared while latched: bind it even if its own startup
        query went unanswered (the latch's reason and source, so it reports the operator's)."""
        latch = link.latch()
        self._publish(link, latch.reason, latch.source)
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

    async def reset(self, link: RobotLink, *, who: str, reason: str) -> EStopReset:
        before = latch_view(link.latch()).model_dump(mode="json")
        engagements = link.engagements
        msg = EStop(
            seq=link.estop_publisher.next_seq(),
            stamp_ns=time.time_ns(),
            engaged=False,
            reason=reason or "reset from the supervisor",
            source=f"supervisor:{who}"[:64],
        )
        acks, refusals = await self.sides.set("estop_reset", keys.estop_reset(link.robot), msg)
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
            self._publish(link, detail, SELF)
            self.store.audit(**audit, after={"engaged": True}, result="refused", detail=detail)
            raise Problem(409, "refused", detail, sides=sides)
        if not failed:
            link.set_latch(False, msg.reason, msg.source)
            audit_id = self.store.audit(**audit, after={"engaged": False}, result="reset")
            return EStopReset(acks=acks, audit_id=audit_id)
        sides = {s: side_answer(s, acks, refusals) for s in [*acks, *failed]}
        # Never leave one side running and the other stopped: engage everything again.
        detail = f"{' and '.join(failed)} did not acknowledge the reset; e-stop engaged again"
        self.engage(link, who=SELF, reason=f"reset incomplete: {detail}"[:200])
        self.store.audit(**audit, after={"engaged": True}, result="refused", detail=detail)
        status = 503 if any(s not in refusals for s in failed) else 409
        raise Problem(status, "unavailable" if status == 503 else "refused", detail, sides=sides)

    async def view(self, link: RobotLink) -> EStopView:
        reports = await self.sides.estops(link)
        return EStopView(
            supervisor=latch_view(link.latch()),
            sides={s: reports.get(s) for s in ENFORCING_SIDES},
        )
