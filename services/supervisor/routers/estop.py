"""The e-stop: engaging is always allowed and never waits; a reset needs both sides' acks.
E-stop for all robots at once; a reset stays per robot (each arm's restart is checked alone)."""

from __future__ import annotations

from fastapi import APIRouter

from services.supervisor.deps import (
    READ,
    READ_ERRORS,
    WRITE_ERRORS,
    Link,
    RobotId,
    SupervisorDep,
    Writer,
    errors,
)
from services.supervisor.models import (
    EStopAllEngaged,
    EStopEngaged,
    EStopRequest,
    EStopReset,
    EStopView,
)

router = APIRouter(prefix="/robots/{robot}", tags=["estop"])
every_robot = APIRouter(tags=["estop"])


@every_robot.post("/estop", response_model=EStopAllEngaged, responses=WRITE_ERRORS)
async def engage_estop_all(
    supervisor: SupervisorDep, who: Writer, body: EStopRequest | None = None
) -> EStopAllEngaged:
    """Engage the e-stop of every robot the supervisor knows: each is published and latched
    at once, then each robot's controller and robot side are asked to acknowledge (in
    parallel); `robots` says per robot what each side answered. A robot that does not answer
    is reported and stays engaged; the others are engaged all the same. There is no reset
    for all: a reset is per robot (`/robots/{robot}/estop/reset`)."""
    fleet = supervisor.fleet
    # Every robot seen has a link (up to fleet.MAX_ROBOTS, which no real cell reaches).
    links = [link for r in fleet.robots() if (link := fleet.link(r, create=True)) is not None]
    return await supervisor.estop.engage_all(links, who=who, reason=body.reason if body else "")


@router.get(
    "/estop",
    response_model=EStopView,
    dependencies=READ,
    responses={**READ_ERRORS, **errors(404)},
)
async def get_estop(link: Link, supervisor: SupervisorDep) -> EStopView:
    """The supervisor's latch and what the controller and robot side report."""
    return await supervisor.estop.view(link)


@router.post(
    "/estop",
    response_model=EStopEngaged,
    responses={**WRITE_ERRORS, **errors(404)},
)
async def engage_estop(
    robot: RobotId,
    supervisor: SupervisorDep,
    who: Writer,
    body: EStopRequest | None = None,
) -> EStopEngaged:
    """Engage: publishes `EStop(engaged=true)` at once (Zenoh SAFETY QoS: never dropped) and
    latches it here. Allowed whatever the state of the robot, also for an id never seen (the
    latch then binds what starts under it later); answers without waiting."""
    # On the event loop, where links are created: a robot id never seen gets its link here.
    link = supervisor.fleet.require(robot, create=True)
    return supervisor.estop.engage(link, who=who, reason=body.reason if body else "")


@router.post(
    "/estop/reset",
    response_model=EStopReset,
    responses={**WRITE_ERRORS, **errors(404, 409, 503)},
)
async def reset_estop(
    link: Link, supervisor: SupervisorDep, who: Writer, body: EStopRequest | None = None
) -> EStopReset:
    """Reset: both the controller and the robot side must acknowledge; if one does not, the
    e-stop is engaged again so that no side runs while the other is stopped."""
    return await supervisor.estop.reset(link, who=who, reason=body.reason if body else "")
