"""Liveness of the supervisor itself."""

from __future__ import annotations

import time

from fastapi import APIRouter

from services.supervisor.deps import SupervisorDep
from services.supervisor.models import Health

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health)
def healthz(supervisor: SupervisorDep) -> Health:
    """Always open (no token), for probes: 200 while the process serves."""
    zenoh_open = not supervisor.node.session.is_closed()
    return Health(
        status="ok" if zenoh_open else "degraded",
        zenoh=zenoh_open,
        uptime_s=(time.time_ns() - supervisor.started_ns) / 1e9,
        robots=supervisor.fleet.robots(),
    )
