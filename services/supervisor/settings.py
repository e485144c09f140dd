"""Supervisor settings: HTTP binding, state directory, tokens (env prefix BIOIMP_)."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, BeforeValidator, Field, field_validator

from bioimp.runtime.settings import ServiceSettings
from schemas.access import DEFAULT_ROLE, Role

TOKEN_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.@-]{0,63}$")
MIN_TOKEN_LENGTH = 16


class TokenSpec(BaseModel):
    token: str
    role: Role = DEFAULT_ROLE


def _spec(value: Any) -> Any:
    """A bare string is a token of the default role (how tokens were given before roles)."""
    return {"token": value} if isinstance(value, str) else value


Token = Annotated[TokenSpec, BeforeValidator(_spec)]


def default_state_dir() -> Path:
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "bioimp" / "supervisor"


class SupervisorSettings(ServiceSettings):
    host: str = Field(
        default="127.0.0.1",
        description="Address to bind; loopback by default so nothing is exposed by accident.",
    )
    port: int = Field(default=8000, ge=0, le=65535, description="TCP port (0: any free port).")
    state_dir: Path = Field(
        default_factory=default_state_dir,
        description="SQLite database (accepted gains/limits, audit log) and generated token.",
    )
    token_file: Path | None = Field(
        default=None,
        description="File of tokens, one `name:token` (role operator) or `name:role:token` per "
        "line; re-read when it changes.",
    )
    tokens: dict[str, Token] = Field(
        default_factory=dict,
        description='Tokens by name: BIOIMP_TOKENS=\'{"alice": "..."}\' (role operator) or '
        '\'{"bob": {"token": "...", "role": "viewer"}}\'.',
    )
    require_read_token: bool = Field(
        default=False, description="Require a token for reads from loopback too."
    )
    max_body_bytes: int = Field(
        default=16 * 1024, ge=256, le=1024 * 1024, description="Larger request bodies get 413."
    )
    ack_timeout_s: float = Field(
        default=2.0,
        gt=0.0,
        le=30.0,
        description="How long a write waits for the controller's / robot side's ack.",
    )
    stream_max_hz: float = Field(
        default=50.0, gt=0.0, le=50.0, description="Upper bound of the telemetry stream rate."
    )
    estop_on_tank_depleted: bool = Field(
        default=False,
        description="Engage the e-stop when a controller reports its energy tank depleted.",
    )

    @field_validator("tokens")
    @classmethod
    def _tokens_are_sound(cls, value: dict[str, TokenSpec]) -> dict[str, TokenSpec]:
        for name, spec in value.items():
            check_token(name, spec.token)
        return value

    @field_validator("token_file")
    @classmethod
    def _token_file_exists(cls, value: Path | None) -> Path | None:
        if value is not None and not value.is_file():
            raise ValueError(f"token file {value} does not exist")
        return value


def check_token(name: str, token: str) -> None:
    if not TOKEN_NAME.fullmatch(name):
        raise ValueError(f"token name {name!r} must be 1-64 of [A-Za-z0-9_.@-]")
    if len(token) < MIN_TOKEN_LENGTH or any(c.isspace() for c in token):
        raise ValueError(
            f"token {name!r} must be at least {MIN_TOKEN_LENGTH} characters, no whitespace"
        )
