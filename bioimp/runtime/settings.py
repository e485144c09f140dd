"""Settings of every command (env prefix BIOIMP_), and those every service shares: robot id
and Zenoh connectivity."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import AfterValidator, Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from schemas.keys import DEFAULT_ROBOT, check_robot_id

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
RobotId = Annotated[str, AfterValidator(check_robot_id)]


class CommandSettings(BaseSettings):
    """Base of every command's settings: option ``--foo-bar`` is field ``foo_bar`` and reads
    ``BIOIMP_FOO_BAR``; flags given override the environment (cli_common.settings_from_args)."""

    model_config = SettingsConfigDict(env_prefix="BIOIMP_", extra="forbid", validate_default=True)


class ServiceSettings(CommandSettings):
    """Base of every service's settings."""

    robot: RobotId = Field(default=DEFAULT_ROBOT, description="Robot id: one key chunk.")
    connect: list[str] = Field(
        default_factory=lambda: [DEFAULT_ROUTER],
        description="Zenoh endpoints to connect to (a router), e.g. tcp/10.0.0.5:7447.",
    )
    listen: list[str] = Field(default_factory=list, description="Zenoh endpoints to listen on.")
    zenoh_config: Path | None = Field(
        default=None, description="A Zenoh JSON5 config file applied before the options above."
    )
    mode: Literal["client", "peer"] = Field(
        default="client", description="Zenoh session mode; services talk through a router."
    )
    log_level: Literal["debug", "info", "warning", "error"] = "info"

    @field_validator("zenoh_config")
    @classmethod
    def _config_exists(cls, value: Path | None) -> Path | None:
        if value is not None and not value.is_file():
            raise ValueError(f"Zenoh config file {value} does not exist")
        return value
