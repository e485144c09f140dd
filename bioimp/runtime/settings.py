"""Settings of every command (env prefix BIOIMP_), and those every service shares: robot id
and Zenoh connectivity."""

from __future__ import annotations

import logging
import os
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

from pydantic import AfterValidator, Field, field_validator
from pydantic.fields import FieldInfo
from pydantic_settings import (
    BaseSettings,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
)

from schemas.keys import DEFAULT_ROBOT, check_robot_id

log = logging.getLogger("bioimp.runtime.settings")
DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
RobotId = Annotated[str, AfterValidator(check_robot_id)]
SessionMode = Literal["client", "peer"]
LogLevel = Literal["debug", "info", "warning", "error"]
_warned: set[tuple[str, str]] = set()


def warn_renamed(old: str, new: str) -> None:
    """A DeprecationWarning naming the new spelling, once per process and old name."""
    if (old, new) in _warned:
        return
    _warned.add((old, new))
    message = f"{old} is deprecated, use {new} (BIOIMP_{new.upper()}, --{new.replace('_', '-')})"
    warnings.warn(message, DeprecationWarning, stacklevel=3)
    log.warning("%s", message)  # DeprecationWarning is hidden by default outside __main__


class _RenamedEnv(PydanticBaseSettingsSource):
    """``BIOIMP_<OLD>`` read as the field's new name, below ``BIOIMP_<NEW>`` in priority."""

    def get_field_value(self, field: FieldInfo, field_name: str) -> tuple[Any, str, bool]:
        return None, field_name, False  # unused: __call__ reads the old names directly

    def __call__(self) -> dict[str, Any]:
        renamed: Mapping[str, str] = getattr(self.settings_cls, "renamed", {})
        prefix = str(self.config.get("env_prefix", "")).lower()
        env = {key.lower(): value for key, value in os.environ.items()}
        found = {}
        for old, new in renamed.items():
            if (value := env.get(f"{prefix}{old}")) is not None:
                warn_renamed(f"BIOIMP_{old.upper()}", new)
                found[new] = value
        return found


class CommandSettings(BaseSettings):
    """Base of every command's settings: option ``--foo-bar`` is field ``foo_bar`` and reads
    ``BIOIMP_FOO_BAR``; flags given override the environment (cli_common.settings_from_args).

    ``renamed`` maps an old field name to its new one: the old name (a keyword, a flag whose
    dest is the old name, or ``BIOIMP_<OLD>``) is still taken, with a DeprecationWarning logged
    once; the new spelling wins when both are given at the same level."""

    model_config = SettingsConfigDict(env_prefix="BIOIMP_", extra="forbid", validate_default=True)
    renamed: ClassVar[Mapping[str, str]] = {}

    def __init__(self, **values: Any) -> None:
        for old, new in self.renamed.items():
            if old in values:
                warn_renamed(f"{old} (--{old.replace('_', '-')})", new)
                value = values.pop(old)
                values.setdefault(new, value)
        super().__init__(**values)

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        old_env = _RenamedEnv(settings_cls)
        return init_settings, env_settings, old_env, dotenv_settings, file_secret_settings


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
    mode: SessionMode = Field(
        default="client", description="Zenoh session mode; services talk through a router."
    )
    log_level: LogLevel = "info"

    @field_validator("zenoh_config")
    @classmethod
    def _config_exists(cls, value: Path | None) -> Path | None:
        if value is not None and not value.is_file():
            raise ValueError(f"Zenoh config file {value} does not exist")
        return value
