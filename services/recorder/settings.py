"""Recorder settings (env prefix BIOIMP_, CLI flags override)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import ClassVar, Literal

from pydantic import Field, field_validator

from bioimp.runtime.settings import ServiceSettings


class RecorderSettings(ServiceSettings):
    renamed: ClassVar[Mapping[str, str]] = {"duration": "duration_s"}

    out: Path = Field(description="The MCAP file to write (overwritten if it exists).")
    keys: str = Field(default="bioimp/**", description="Zenoh key expression to record.")
    duration_s: float | None = Field(
        default=None, gt=0.0, description="Stop after this many seconds of wall time."
    )
    queue_size: int = Field(
        default=200_000,
        ge=1000,
        description=(
            "Samples the writer may fall behind by before new ones are dropped (and counted). "
            "200k is about a minute of the 1 kHz lockstep streams, a few hundred MB at worst."
        ),
    )
    compression: Literal["zstd", "lz4", "none"] = Field(
        default="zstd", description="MCAP chunk compression."
    )
    chunk_size: int = Field(
        default=1 << 20, ge=1 << 12, description="MCAP chunk size before compression, bytes."
    )

    @field_validator("out")
    @classmethod
    def _parent_exists(cls, value: Path) -> Path:
        if not value.parent.is_dir():
            raise ValueError(f"directory {value.parent} does not exist")
        return value
