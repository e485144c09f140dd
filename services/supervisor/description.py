"""The robot's description as the API shows it: asked of the robot side at each read (it is
the robot side's to change; a cached copy could show joints the robot no longer has)."""

from __future__ import annotations

from services.supervisor.errors import Problem
from services.supervisor.fleet import RobotLink
from services.supervisor.models import DescriptionView
from services.supervisor.sides import Sides


async def describe(sides: Sides, link: RobotLink) -> DescriptionView:
    found, errors = await sides.descriptions(link)
    if errors:
        raise Problem(503, "unavailable", f"the robot side could not describe itself: {errors[0]}")
    if not found:
        raise Problem(
            503, "unavailable", f"no robot side of {link.robot!r} answered its description"
        )
    if len({d.urdf_sha256 for d in found}) > 1:
        raise Problem(
            503, "unavailable", f"{len(found)} robot sides answer with different descriptions"
        )
    return DescriptionView.model_validate(found[0].model_dump(exclude={"urdf", "inertia_min"}))
