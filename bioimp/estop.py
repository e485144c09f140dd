"""The e-stop a process finds latched when it starts.

Every process that commands or forwards torque (controller, sim, gateway) asks the ``estop``
queryables of its robot once at start, before it subscribes or serves anything, and starts
latched if any side reports engaged: an e-stop engaged while it was down, or before it ever
ran, binds it from its first tick. (The supervisor also publishes its latch again when one of
them appears, for a process whose query went unanswered.)
"""

from __future__ import annotations

import logging

import zenoh

from bioimp import bus
from schemas import keys
from schemas.messages import EStopReport

log = logging.getLogger("bioimp.estop")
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
