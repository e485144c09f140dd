"""The e-stop's two keys, and the e-stop a process finds latched when it starts.

``estop`` engages (a put, or a set query) and reads (a get); ``estop/reset`` resets (a set
query). Every side serves both with ``engage_only`` on the first, and takes published e-stops
through ``subscribe_engage``: a reset never arrives on the key anyone may write.

Every process that commands or forwards torque (controller, sim, gateway) asks the ``estop``
queryables of its robot once at start, before it subscribes or serves anything, and starts
latched if any side reports engaged: an e-stop engaged while it was down, or before it ever
ran, binds it from its first tick. (The supervisor also publishes its latch again when one of
them appears, for a process whose query went unanswered.)
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import zenoh
from pydantic import BaseModel

from bioimp.runtime import bus
from schemas import keys
from schemas.messages import ErrorReply, EStop, EStopReport

log = logging.getLogger("bioimp.runtime.estop")
RESET_KEY_HINT = "bioimp/{robot}/estop/reset"
STARTUP_QUERY_S = 2.0
"""How long a starting process waits for the e-stop queryables. They answer in milliseconds and
the query returns once all have; the bound only matters for a slow one, and on a loaded
machine 0.5 s let a starting gateway miss an engaged latch (the supervisor's re-send covers a
real supervisor, not every holder of a latch)."""


def latched_at_startup(
    session: zenoh.Session, robot: str, timeout_s: float = STARTUP_QUERY_S
) -> EStopReport | None:
    """The engaged report to latch, its reason naming the side that had it; None if no side
    that answered is engaged."""
    for reply in bus.query(session, keys.estop(robot), EStopReport, timeout=timeout_s):
        report = reply.value
        if report is not None and report.engaged:
            log.warning("e-stop is latched on the %s side: starting stopped", report.side)
            reason = f"latched at startup ({report.side}): {report.reason}"[:200]
            return report.model_copy(update={"reason": reason})
    return None


def engage_only(
    side: str, set_estop: Callable[[EStop], BaseModel | ErrorReply]
) -> Callable[[EStop], BaseModel | ErrorReply]:
    """The set handler of the ``estop`` key: engages; a reset there is refused (resets go to
    ``estop/reset``, which the router lets only the supervisor ask)."""

    def on_set(estop: EStop) -> BaseModel | ErrorReply:
        if estop.engaged:
            return set_estop(estop)
        return ErrorReply(
            error="refused",
            detail=f"a reset is a query on {RESET_KEY_HINT}, not on the estop key",
            side=side,  # type: ignore[arg-type]
        )

    return on_set


def subscribe_engage(
    session: zenoh.Session,
    robot: str,
    on_engage: Callable[[EStop], None],
    rejects: bus.RejectCounter,
) -> zenoh.Subscriber:
    """E-stops published on ``estop``: each engaged one reaches ``on_engage``; a published
    reset is counted (``reset_by_put``) and ignored, since anyone may publish there."""

    def on_message(estop: EStop, _sample: zenoh.Sample) -> None:
        if estop.engaged:
            on_engage(estop)
        else:
            rejects.reject("reset_by_put", f"{estop.source}: a reset is only taken as a query")

    return bus.subscribe(session, keys.estop(robot), EStop, on_message, rejects)


def serve_estop(
    session: zenoh.Session,
    robot: str,
    get_estop: Callable[[], BaseModel],
    set_estop: Callable[[EStop], BaseModel | ErrorReply],
    rejects: bus.RejectCounter,
    side: str,
) -> list[Callable[[], None]]:
    """Serve ``estop`` (get; set engages only) and ``estop/reset`` (set: reset or engage)."""
    return [
        bus.serve(
            session,
            keys.estop(robot),
            EStop,
            get_estop,
            engage_only(side, set_estop),
            rejects,
            side,
        ),
        bus.serve(session, keys.estop_reset(robot), EStop, get_estop, set_estop, rejects, side),
    ]
