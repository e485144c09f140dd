"""Gains writes: read from the controller, merged and validated here, guarded for stability at
the controller's rate, set with the revision they replace, recorded only once acknowledged."""

from __future__ import annotations

import time
from typing import Any

from pydantic import ValidationError

from schemas import keys
from schemas.messages import ErrorReply, Gains
from services.supervisor.errors import Problem, refusal_fields, validation_problem
from services.supervisor.fleet import RobotLink
from services.supervisor.models import FieldError, GainsApplied, GainsPatch
from services.supervisor.sides import Sides, dump
from services.supervisor.store import Store


def same_gains(a: Gains, b: Gains) -> bool:
    return dump(a) == dump(b)


def merge_gains(current: Gains, new: Gains | GainsPatch) -> Gains:
    """``new`` (all the gains, or a patch of some over ``current``) for the robot's n joints:
    a one-value vector stands for every joint."""
    if isinstance(new, GainsPatch):
        data = current.model_dump(exclude={"expected_revision"})
        data.update(new.model_dump(include=new.model_fields_set))
    try:
        gains = Gains.model_validate(data) if isinstance(new, GainsPatch) else new
        return gains.for_joints(current.n)
    except ValidationError as exc:
        raise validation_problem(exc) from None


class GainsWrites:
    def __init__(self, sides: Sides, store: Store) -> None:
        self.sides = sides
        self.store = store

    async def read(self, link: RobotLink) -> Gains:
        gains = await self.sides.controller_gains(link)
        if gains is None:
            raise Problem(
                503,
                "unavailable",
                f"the controller of {link.robot} did not answer within "
                f"{self.sides.ack_timeout_s} s",
                sides={"controller": "no reply"},
            )
        return gains

    async def write(
        self,
        link: RobotLink,
        *,
        who: str,
        action: str,
        new: Gains | GainsPatch,
        if_match: int | None,
    ) -> GainsApplied:
        async with link.write_lock:
            current = await self.read(link)
            is_patch = isinstance(new, GainsPatch)
            target = merge_gains(current, new)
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
            payload = target.model_copy(
                update={"revision": current.revision, "expected_revision": expected}
            )
            acks, refusals = await self.sides.set("gains", keys.gains(link.robot), payload)
            ack = acks.get("controller")
            if ack is None:
                problem = self._refusal(link, refusals.get("controller"), current.revision)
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

    def _refusal(self, link: RobotLink, error: ErrorReply | None, revision: int) -> Problem:
        if error is None:
            return Problem(
                503,
                "unavailable",
                f"the controller of {link.robot} did not acknowledge within "
                f"{self.sides.ack_timeout_s} s; nothing was recorded",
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
            fields = refusal_fields(error)
            return Problem(422, "validation", error.detail, sides=sides, fields=fields)
        return Problem(503, "refused", error.detail, sides=sides)
