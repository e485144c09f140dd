"""The controller's gains: read, replace, merge, or apply a preset; every write acknowledged."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, Path, Response

from schemas.messages import Gains
from schemas.presets import PRESETS, preset
from services.supervisor.deps import (
    READ,
    READ_ERRORS,
    WRITE_ERRORS,
    IfMatch,
    Link,
    SupervisorDep,
    Writer,
    errors,
)
from services.supervisor.errors import Problem
from services.supervisor.models import GAINS_EXAMPLES, GainsApplied, GainsPatch

router = APIRouter(prefix="/robots/{robot}", tags=["gains"])
ETAG = {"ETag": {"description": 'The gains revision, quoted: "3".', "schema": {"type": "string"}}}
WRITE_RESPONSES = {
    200: {"description": "Applied: the controller acknowledged it.", "headers": ETAG},
    **WRITE_ERRORS,
    **errors(404, 409, 503),
}


def _etag(response: Response, revision: int) -> None:
    response.headers["ETag"] = f'"{revision}"'


@router.get(
    "/gains",
    response_model=Gains,
    dependencies=READ,
    responses={200: {"headers": ETAG}, **READ_ERRORS, **errors(404, 503)},
)
async def get_gains(link: Link, supervisor: SupervisorDep, response: Response) -> Gains:
    """The controller's current gains, read from the controller; the ETag is the revision."""
    gains = await supervisor.gains.read(link)
    _etag(response, gains.revision)
    return gains


@router.put("/gains", response_model=GainsApplied, responses=WRITE_RESPONSES)
async def put_gains(
    link: Link,
    supervisor: SupervisorDep,
    who: Writer,
    expected: IfMatch,
    response: Response,
    gains: Annotated[Gains, Body(openapi_examples=GAINS_EXAMPLES)],
) -> GainsApplied:
    """Replace all gains. Validated here first, then set through the controller; answers after
    its ack. `revision` and `expected_revision` in the body are ignored: use If-Match."""
    applied = await supervisor.gains.write(
        link, who=who, action="gains.put", new=gains, if_match=expected
    )
    _etag(response, applied.revision)
    return applied


@router.patch("/gains", response_model=GainsApplied, responses=WRITE_RESPONSES)
async def patch_gains(
    link: Link,
    supervisor: SupervisorDep,
    who: Writer,
    expected: IfMatch,
    response: Response,
    patch: GainsPatch,
) -> GainsApplied:
    """Change some gains: merged onto the controller's current gains, the merge validated, and
    set on condition that nobody changed them in between (409 otherwise)."""
    applied = await supervisor.gains.write(
        link, who=who, action="gains.patch", new=patch, if_match=expected
    )
    _etag(response, applied.revision)
    return applied


@router.post(
    "/gains/preset/{name}",
    response_model=GainsApplied,
    responses=WRITE_RESPONSES,
)
async def apply_preset(
    link: Link,
    supervisor: SupervisorDep,
    who: Writer,
    expected: IfMatch,
    response: Response,
    name: Annotated[str, Path(description="Preset name.", examples=sorted(PRESETS))],
) -> GainsApplied:
    """Apply a preset (see `GET /presets`), like a PUT of its gains."""
    if name not in PRESETS:
        raise Problem(404, "not_found", f"no preset {name!r}; choose one of {sorted(PRESETS)}")
    applied = await supervisor.gains.write(
        link, who=who, action=f"gains.preset.{name}", new=preset(name), if_match=expected
    )
    _etag(response, applied.revision)
    return applied
