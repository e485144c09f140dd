"""Encode models to JSON bytes and decode payloads into models, never raising on bad input."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError

M = TypeVar("M", bound=BaseModel)

MAX_PAYLOAD_BYTES: Final = 64 * 1024
"""Larger payloads are refused before parsing: no contract message comes near it."""

RejectReason = Literal["too_large", "malformed", "validation", "wrong_schema"]


class Violation(BaseModel):
    """One broken rule, structured: which field (dotted, ``effort.3``) and pydantic's error type
    (``finite_number``, ``too_short``, ...), so no receiver ever parses ``message``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    field: str = Field(max_length=64)
    type: str = Field(max_length=64)
    message: str = Field(default="", max_length=300)


MAX_VIOLATIONS: Final = 32
"""A refusal names at most this many broken rules (a 7-vector of NaN is 7)."""


def violations_of(exc: ValidationError) -> tuple[Violation, ...]:
    return tuple(
        Violation(
            field=(".".join(str(p) for p in err["loc"]) or "(body)")[:64],
            type=err["type"][:64],
            message=err["msg"][:300],
        )
        for err in exc.errors(include_url=False)[:MAX_VIOLATIONS]
    )


@dataclass(frozen=True, slots=True)
class Rejected:
    """A payload that could not become a model; ``reason`` is a counter label, ``violations``
    the rules broken (for ``validation``)."""

    reason: RejectReason
    detail: str
    violations: tuple[Violation, ...] = ()


def encoding_of(model: type[BaseModel]) -> str:
    """The Zenoh encoding string: JSON plus the schema (model) name."""
    return f"application/json;bioimp/{model.__name__}"


def encode(message: BaseModel) -> bytes:
    return message.model_dump_json().encode()


def decode(
    model: type[M], payload: bytes | bytearray | memoryview, encoding: str | None = None
) -> M | Rejected:
    if len(payload) > MAX_PAYLOAD_BYTES:
        return Rejected("too_large", f"{len(payload)} bytes > {MAX_PAYLOAD_BYTES}")
    if encoding is not None and ";" in encoding and encoding != encoding_of(model):
        return Rejected("wrong_schema", f"expected {encoding_of(model)}, got {encoding}")
    try:
        return model.model_validate_json(bytes(payload))
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        if errors and errors[0]["type"] in ("json_invalid", "json_type"):
            return Rejected("malformed", errors[0]["msg"])
        return Rejected("validation", describe(exc), violations_of(exc))
    except (ValueError, TypeError, UnicodeDecodeError) as exc:  # defensive: never escape
        return Rejected("malformed", str(exc))


def describe(exc: ValidationError) -> str:
    """One line per error, each naming the field and the rule broken."""
    lines = []
    for err in exc.errors(include_url=False):
        loc = ".".join(str(p) for p in err["loc"]) or "(body)"
        lines.append(f"{loc}: {err['msg']}")
    return "; ".join(lines)
