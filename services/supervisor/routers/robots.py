"""Robots seen on the bus and a per-robot overview."""

from __future__ import annotations

from fastapi import APIRouter

from services.supervisor.deps import READ, READ_ERRORS, Link, SupervisorDep, errors
from services.supervisor.estop import latch_view
from services.supervisor.models import RobotOverview, RobotSummary

router = APIRouter(tags=["robots"], dependencies=READ)
per_robot = APIRouter(prefix="/robots/{robot}", tags=["robots"], dependencies=READ)


@router.get("/robots", response_model=list[RobotSummary], responses=READ_ERRORS)
def list_robots(supervisor: SupervisorDep) -> list[RobotSummary]:
    """Robots seen through their services' liveliness tokens, with the services alive."""
    fleet = supervisor.fleet
    return [RobotSummary(robot=r, services=fleet.services(r)) for r in fleet.robots()]


@per_robot.get(
    "/status",
    response_model=RobotOverview,
    responses={**READ_ERRORS, **errors(404)},
)
def robot_status(link: Link, supervisor: SupervisorDep) -> RobotOverview:
    """Services alive, the latest controller and robot-side status, e-stop latch, and the
    revisions of the last accepted gains and limits."""
    gains = supervisor.store.latest_gains(link.robot)
    limits = supervisor.store.latest_limits(link.robot)
    return RobotOverview(
        robot=link.robot,
        services=supervisor.fleet.services(link.robot),
        controller=link.controller_status,
        robot_side=link.robot_status,
        estop=latch_view(link.latch()),
        gains_revision=None if gains is None else gains.revision,
        limits_revision=None if limits is None else limits.revision,
    )
