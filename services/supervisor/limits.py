"""Limits writes: applied only when the controller AND the robot side acknowledge; a side that
applied them while the other did not is rolled back to the limits it had."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from schemas import keys
from schemas.messages import Ack, ErrorReply, SafetyLimits
from services.supervisor.errors import Problem, refusal_fields
from services.supervisor.fleet import RobotLink
from services.supervisor.models import LimitsApplied, LimitsView
from services.supervisor.sides import ENFORCING_SIDES, Sides, dump
from services.supervisor.store import Store


class LimitsWrites:
    def __init__(self, sides: Sides, store: Store, on_disagree: Callable[[str], None]) -> None:
        """``on_disagree(robot)``: the sides may now run different limits (a failed rollback)."""
        self.sides = sides
        self.store = store
        self._on_disagree = on_disagree

    async def read(self, link: RobotLink) -> LimitsView:
        sides = await self.sides.limits(link)
        values = [sides.get(s) for s in ENFORCING_SIDES]
        return LimitsView(
            accepted=self.store.latest_limits(link.robot),
            sides=dict(zip(ENFORCING_SIDES, values, strict=True)),
            consistent=all(values) and values[0] == values[1],
        )

    async def write(self, link: RobotLink, *, who: str, limits: SafetyLimits) -> LimitsApplied:
        async with link.write_lock:
            before = await self.sides.limits(link)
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
            acks, refusals = await self.sides.set("limits", keys.limits(link.robot), proposal)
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
            problem, result = await self._partial(link, before, acks, refusals)
            self.store.audit(
                **audit, after=dump(proposal), result=result, detail=problem.body.detail
            )
            raise problem

    async def _partial(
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
            rollback, _ = await self.sides.set(
                "limits_rollback", keys.limits(link.robot), before[side]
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
            self._on_disagree(link.robot)
        problem = _problem(failed, sides, refusals, detail, partial=bool(acks))
        if not acks:
            return problem, problem.body.error
        return problem, "rollback_failed" if stuck else "rolled_back"


def _problem(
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
        fields = [f for s in failed for f in refusal_fields(refusals[s])]
        return Problem(422, "validation", detail, sides=sides, fields=fields)
    return Problem(409, "refused", detail, sides=sides)
