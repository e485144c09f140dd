"""The audit log: every write that reached the bus, and the supervisor's own reconciliation."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from schemas.keys import ROBOT_ID_PATTERN
from services.supervisor.deps import READ, READ_ERRORS, SupervisorDep
from services.supervisor.models import AuditEntry

router = APIRouter(tags=["audit"], dependencies=READ)


@router.get("/audit", response_model=list[AuditEntry], responses=READ_ERRORS)
def list_audit(
    supervisor: SupervisorDep,
    limit: Annotated[int, Query(ge=1, le=1000, description="At most this many.")] = 100,
    robot: Annotated[str | None, Query(pattern=ROBOT_ID_PATTERN)] = None,
    before_id: Annotated[
        int | None, Query(ge=1, description="Page back: entries older than this id.")
    ] = None,
) -> list[AuditEntry]:
    """Newest first: when, who (token name), what (before → after), result."""
    return supervisor.audit_entries(limit=limit, robot=robot, before_id=before_id)
