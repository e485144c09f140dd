"""The supervisor's queries to the sides that enforce its writes (controller and robot side),
each in a worker thread (they block up to ``ack_timeout_s``), every reply counted in metrics."""

from __future__ import annotations

import asyncio
import logging
from typing import Any, Final, TypeVar

import zenoh
from pydantic import BaseModel

from bioimp.runtime import bus
from schemas import keys
from schemas.description import RobotDescription
from schemas.messages import Ack, ErrorReply, EStopReport, Gains, LimitsReport, SafetyLimits
from services.supervisor.fleet import RobotLink
from services.supervisor.metrics import Metrics

log = logging.getLogger("bioimp.supervisor")
M = TypeVar("M", bound=BaseModel)
ENFORCING_SIDES: Final = ("controller", "robot")
SELF: Final = "supervisor"
"""``who`` of the supervisor's own writes (reconciliation, re-asserted e-stops) in the audit log."""


def dump(model: BaseModel | None) -> Any:
    return None if model is None else model.model_dump(mode="json", exclude={"expected_revision"})


class Sides:
    def __init__(self, session: zenoh.Session, ack_timeout_s: float, metrics: Metrics) -> None:
        self.session = session
        self.ack_timeout_s = ack_timeout_s
        self.metrics = metrics

    async def query(
        self, key: str, model: type[M], payload: BaseModel | None = None
    ) -> list[bus.QueryReply[M]]:
        return await asyncio.to_thread(
            bus.query, self.session, key, model, payload, self.ack_timeout_s
        )

    async def set(
        self, what: str, key: str, payload: BaseModel
    ) -> tuple[dict[str, Ack], dict[str, ErrorReply]]:
        """Send a set; the acks and the refusals by side (no reply: in neither)."""
        acks: dict[str, Ack] = {}
        refusals: dict[str, ErrorReply] = {}
        for reply in await self.query(key, Ack, payload):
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

    async def controller_gains(self, link: RobotLink) -> Gains | None:
        replies = await self.query(keys.gains(link.robot), Gains)
        return next((r.value for r in replies if r.value is not None), None)

    async def limits(self, link: RobotLink) -> dict[str, SafetyLimits]:
        replies = await self.query(keys.limits(link.robot), LimitsReport)
        return {
            r.value.side: r.value.limits
            for r in replies
            if r.value is not None and r.value.side in ENFORCING_SIDES
        }

    async def estops(self, link: RobotLink) -> dict[str, EStopReport]:
        replies = await self.query(keys.estop(link.robot), EStopReport)
        return {r.value.side: r.value for r in replies if r.value is not None}

    async def descriptions(self, link: RobotLink) -> tuple[list[RobotDescription], list[str]]:
        """What the robot side answers on ``description``: the descriptions, and the errors."""
        replies = await self.query(keys.description(link.robot), RobotDescription)
        found = [r.value for r in replies if r.value is not None]
        return found, [r.error.detail for r in replies if r.error is not None]
