"""Safety limits: applied only when the controller AND the robot side both acknowledge."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body

from schemas.messages import SafetyLimits
from services.supervisor.deps import (
    READ,
    READ_ERRORS,
    WRITE_ERRORS,
    Link,
    SupervisorDep,
    Writer,
    errors,
)
from services.supervisor.models import LIMITS_EXAMPLE, LimitsApplied, LimitsView

router = APIRouter(prefix="/robots/{robot}", tags=["limits"])


@router.get(
    "/limits",
    response_model=LimitsView,
    dependencies=READ,
    responses={**READ_ERRORS, **errors(404)},
)
async def get_limits(link: Link, supervisor: SupervisorDep) -> LimitsView:
    """The last accepted limits and what each enforcing side reports now."""
    return await supervisor.limits.read(link)


@router.put(
    "/limits",
    response_model=LimitsApplied,
    responses={
        200: {"description": "Both the controller and the robot side acknowledged."},
        **WRITE_ERRORS,
        **errors(404, 409, 503),
    },
)
async def put_limits(
    link: Link,
    supervisor: SupervisorDep,
    who: Writer,
    limits: Annotated[SafetyLimits, Body(openapi_examples=LIMITS_EXAMPLE)],
) -> LimitsApplied:
    """Replace the safety limits (validated against the robot model's hard caps). The
    supervisor proposes the next revision; if only one side acknowledges, that side is rolled
    back to its previous limits and `sides` says which side failed. `revision` is ignored."""
    return await supervisor.limits.write(link, who=who, limits=limits)
