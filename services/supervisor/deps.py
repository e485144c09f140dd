"""FastAPI dependencies: the supervisor, who is calling (tokens), path and header parameters."""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, Any

from fastapi import Depends, Header, Path, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from schemas.access import Role, allows
from schemas.keys import ROBOT_ID_PATTERN
from services.supervisor.core import Supervisor
from services.supervisor.errors import Problem
from services.supervisor.fleet import RobotLink
from services.supervisor.models import ApiError, FieldError
from services.supervisor.security import Holder, TokenSet, is_loopback

bearer = HTTPBearer(
    auto_error=False,
    description="A token (see docs/api.md): its role says what it may do — viewer reads, "
    "operator also writes gains, limits, presets and the e-stop, admin also lists tokens. "
    "Reads from loopback need none unless the supervisor runs with --require-read-token.",
)
Credentials = Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]


def get_supervisor(request: Request) -> Supervisor:
    supervisor: Supervisor = request.app.state.supervisor
    return supervisor


SupervisorDep = Annotated[Supervisor, Depends(get_supervisor)]


def _identify(request: Request, credentials: HTTPAuthorizationCredentials | None) -> Holder:
    if credentials is None or not credentials.credentials:
        raise Problem(
            401,
            "unauthorized",
            "this needs `Authorization: Bearer <token>`",
            headers={"WWW-Authenticate": "Bearer"},
        )
    tokens: TokenSet = request.app.state.tokens
    holder = tokens.identify(credentials.credentials)
    if holder is None:
        raise Problem(403, "forbidden", "the token is not valid for this supervisor")
    return holder


def needs(role: Role) -> Callable[[Request, HTTPAuthorizationCredentials | None], str]:
    """A dependency: the calling token's holder (its name, for the audit log); 401 without a
    token, 403 with a wrong one or one whose role is below ``role``."""

    def check(request: Request, credentials: Credentials) -> str:
        holder = _identify(request, credentials)
        if not allows(holder.role, role):
            raise Problem(
                403,
                "forbidden",
                f"this needs a token of role {role}; {holder.name}'s is {holder.role}",
            )
        return holder.name

    return check


def reader(request: Request, credentials: Credentials) -> None:
    """Reads: any valid token (viewer and up); from loopback none, unless configured."""
    supervisor: Supervisor = request.app.state.supervisor
    client = request.client.host if request.client else None
    if supervisor.settings.require_read_token or not is_loopback(client):
        _identify(request, credentials)


Writer = Annotated[str, Depends(needs("operator"))]
Admin = Annotated[str, Depends(needs("admin"))]
READ = [Depends(reader)]

RobotId = Annotated[
    str,
    Path(
        pattern=ROBOT_ID_PATTERN,
        description="Robot id, one key chunk.",
        examples=["baxter-left"],
    ),
]


async def robot_link(robot: RobotId, supervisor: SupervisorDep) -> RobotLink:
    return supervisor.fleet.require(robot)


Link = Annotated[RobotLink, Depends(robot_link)]


def if_match(
    value: Annotated[
        str | None,
        Header(
            alias="If-Match",
            description='Apply only if the gains are still at this revision: the ETag, e.g. "3".',
            examples=['"3"'],
        ),
    ] = None,
) -> int | None:
    if value is None or value.strip() == "*":
        return None
    text = value.strip().removeprefix("W/").strip('"')
    if not text.isdigit() or len(text) > 18:
        raise Problem(
            422,
            "validation",
            'If-Match must be a gains ETag such as "3"',
            fields=[FieldError(field="If-Match", message="not a revision", type="value_error")],
        )
    return int(text)


IfMatch = Annotated[int | None, Depends(if_match)]

DESCRIPTIONS = {
    401: "No `Authorization: Bearer` token.",
    403: "The token is not valid, or its role may not do this.",
    404: "Unknown robot or preset.",
    409: "Revision conflict (If-Match), or a side refused.",
    413: "The request body is larger than the supervisor accepts.",
    422: "Invalid request: `fields` lists each invalid field.",
    503: "The controller or robot side is absent or did not answer in time; nothing changed.",
}


def errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    return {code: {"model": ApiError, "description": DESCRIPTIONS[code]} for code in codes}


def json_errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    """Errors of a route whose success is not JSON (FastAPI would document them as its type)."""
    schema = {"$ref": "#/components/schemas/ApiError"}
    return {
        code: {
            "description": DESCRIPTIONS[code],
            "content": {"application/json": {"schema": schema}},
        }
        for code in codes
    }


READ_ERRORS = errors(401, 403, 422)
WRITE_ERRORS = errors(401, 403, 413, 422)
