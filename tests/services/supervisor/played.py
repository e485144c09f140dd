"""A controller or robot side played by the test over real Zenoh, for the answers a real one
gives only in faults: it serves the contract's ``limits`` and ``estop`` queryables, keeps what
it applied, and answers each set as its plan says — ack, refuse, refuse as invalid (with
the broken rules, structured), never reply, or hold it until released."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Literal

import zenoh
from pydantic import BaseModel

from bioimp.runtime import bus
from schemas import keys
from schemas.codec import Rejected, Violation, decode, encode, encoding_of
from schemas.messages import (
    Ack,
    ErrorReply,
    EStop,
    EStopReport,
    LimitsReport,
    SafetyLimits,
)

Answer = Literal["ack", "refuse", "invalid", "silent", "hold"]
INVALID = Violation(
    field="effort_max.3", type="less_than_equal", message="Input should be less than or equal to 20"
)
"""The rule an ``invalid`` answer says the set broke."""
Side = Literal["controller", "robot"]


class PlayedSide:
    def __init__(
        self, session: zenoh.Session, robot: str, side: Side, *, alive: bool = True
    ) -> None:
        """``alive``: declare the side's ``health`` token (the supervisor then reconciles it)."""
        self.side = side
        self.limits = SafetyLimits()
        self.engaged = False
        self.plan: dict[str, list[Answer]] = {"limits": [], "estop": []}
        """Answers to the next sets on each key, in order; "ack" once used up."""
        self.sets: dict[str, list[BaseModel]] = {"limits": [], "estop": []}
        self.samples: list[EStop] = []
        self._lock = threading.Lock()
        self._held: list[zenoh.Query] = []
        self._holding: list[tuple[zenoh.Query, EStop]] = []
        self._undeclare: list[Callable[[], None]] = [
            session.declare_queryable(keys.limits(robot), self._on_limits).undeclare,
            session.declare_queryable(keys.estop(robot), self._on_estop).undeclare,
            session.declare_queryable(keys.estop_reset(robot), self._on_estop).undeclare,
            bus.subscribe(
                session, keys.estop(robot), EStop, self._on_sample, bus.RejectCounter("played")
            ).undeclare,
        ]
        if alive:
            token = bus.declare_token(session, keys.health(robot, side))
            self._undeclare.append(token.undeclare)

    def _on_sample(self, msg: EStop, _sample: zenoh.Sample) -> None:
        with self._lock:
            self.samples.append(msg)
            self.engaged = msg.engaged

    def _on_limits(self, query: zenoh.Query) -> None:
        if query.payload is None:
            self._reply(query, LimitsReport(side=self.side, limits=self.limits))
            return
        limits = decode(SafetyLimits, query.payload.to_bytes())
        assert not isinstance(limits, Rejected), limits
        if self._answer(query, "limits", limits) == "ack":
            self.limits = limits
            self._reply(query, Ack(side=self.side, revision=limits.revision))

    def _on_estop(self, query: zenoh.Query) -> None:
        if query.payload is None:
            self._reply(query, EStopReport(side=self.side, engaged=self.engaged))
            return
        estop = decode(EStop, query.payload.to_bytes())
        assert not isinstance(estop, Rejected), estop
        answer = self._answer(query, "estop", estop)
        if answer == "ack":
            self.engaged = estop.engaged
            self._reply(query, Ack(side=self.side))
        elif answer == "hold":
            with self._lock:
                self._holding.append((query, estop))

    @property
    def holding(self) -> bool:
        with self._lock:
            return bool(self._holding)

    def release(self) -> None:
        """Apply and ack the e-stop sets held so far (late, but within the querier's timeout)."""
        with self._lock:
            held, self._holding = self._holding, []
        for query, estop in held:
            self.engaged = estop.engaged
            self._reply(query, Ack(side=self.side))
            query.drop()

    def _answer(self, query: zenoh.Query, what: str, value: BaseModel) -> Answer:
        with self._lock:
            self.sets[what].append(value)
            answer = self.plan[what].pop(0) if self.plan[what] else "ack"
            if answer == "silent":
                self._held.append(query)  # never answered: the querier waits out its timeout
        if answer == "refuse":
            refusal = ErrorReply(
                error="refused", detail=f"the played {self.side} refuses", side=self.side
            )
            query.reply_err(encode(refusal), encoding=zenoh.Encoding(encoding_of(ErrorReply)))
        elif answer == "invalid":
            refusal = ErrorReply(
                error="validation",
                detail=f"{INVALID.field}: {INVALID.message}",
                side=self.side,
                violations=[INVALID],
            )
            query.reply_err(encode(refusal), encoding=zenoh.Encoding(encoding_of(ErrorReply)))
        return answer

    def _reply(self, query: zenoh.Query, value: BaseModel) -> None:
        query.reply(
            query.key_expr, encode(value), encoding=zenoh.Encoding(encoding_of(type(value)))
        )

    def close(self) -> None:
        for undeclare in reversed(self._undeclare):
            undeclare()
        self.release()
        with self._lock:
            held, self._held = self._held, []
        for query in held:
            query.drop()
