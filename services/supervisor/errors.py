"""The API's error answer as a plain exception, and pydantic's errors and the sides' structured
refusals as the API's ``FieldError``s. No HTTP type here: the app maps ``Problem`` to a response."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

from pydantic import ValidationError

from schemas.codec import Violation
from schemas.messages import ApiErrorCode, ErrorReply
from services.supervisor.models import ApiError, FieldError


class Problem(Exception):
    """An error answer: becomes an ``ApiError`` response with ``status``."""

    def __init__(
        self,
        status: int,
        error: ApiErrorCode,
        detail: str,
        *,
        fields: Sequence[FieldError] = (),
        sides: dict[str, str] | None = None,
        current_revision: int | None = None,
        headers: dict[str, str] | None = None,
    ) -> None:
        super().__init__(detail)
        self.status = status
        self.headers = headers
        self.body = ApiError(
            error=error,
            detail=detail,
            fields=list(fields),
            sides=sides or {},
            current_revision=current_revision,
        )


def field_errors(errors: Iterable[Any]) -> list[FieldError]:
    """Pydantic errors as ``FieldError``s (rules across fields are located too: schemas'
    ``invalid``)."""
    out = []
    for err in errors:
        loc = [str(p) for p in err["loc"]]
        if loc[:1] == ["body"]:  # FastAPI's marker for the request body
            loc = loc[1:]
        message = str(err["msg"]).removeprefix("Value error, ")
        out.append(
            FieldError(field=".".join(loc) or "(body)", message=message, type=str(err["type"]))
        )
    return out


def validation_problem(exc: ValidationError) -> Problem:
    fields = field_errors(exc.errors(include_url=False))
    return Problem(422, "validation", f"{len(fields)} invalid field(s)", fields=fields)


def violation_field(violation: Violation) -> FieldError:
    return FieldError(
        field=violation.field,
        message=violation.message.removeprefix("Value error, "),
        type=violation.type,
    )


def refusal_fields(refusal: ErrorReply) -> list[FieldError]:
    """A side's validation refusal as ``FieldError``s: its violations (field and pydantic type
    as the side found them), else the one field it names, else the whole body."""
    if refusal.violations:
        return [violation_field(v) for v in refusal.violations]
    return [FieldError(field=refusal.field or "(body)", message=refusal.detail, type="value_error")]
