"""The robot's description (joints, limits, model), asked of its robot side."""

from __future__ import annotations

from fastapi import APIRouter

from services.supervisor.deps import READ, READ_ERRORS, Link, SupervisorDep, errors
from services.supervisor.description import describe
from services.supervisor.models import DescriptionView

router = APIRouter(prefix="/robots/{robot}", tags=["robots"], dependencies=READ)


@router.get(
    "/description",
    response_model=DescriptionView,
    responses={**READ_ERRORS, **errors(404, 503)},
)
async def get_description(link: Link, supervisor: SupervisorDep) -> DescriptionView:
    """The robot side's description of the arm: model, joint names in command order, n, and
    its joint range, speed and torque caps (the URDF itself only by its sha256)."""
    return await describe(supervisor.sides, link)
