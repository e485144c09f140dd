"""Controller settings (env prefix BIOIMP_, CLI flags override)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import ClassVar

from pydantic import Field

from bioimp.runtime.settings import ServiceSettings
from schemas.presets import PresetName
from schemas.status import ControllerClock


class ControllerSettings(ServiceSettings):
    renamed: ClassVar[Mapping[str, str]] = {"rate": "rate_hz", "status_period": "status_period_s"}

    preset: PresetName = Field(
        default="disturbance", description="Gain preset to start from (the paper's values)."
    )
    clock: ControllerClock = Field(
        default="state",
        description="state: one tick per JointState received; internal: own deadline timer.",
    )
    rate_hz: float = Field(
        default=1000.0,
        ge=10.0,
        le=5000.0,
        description="Internal clock rate, Hz; with the state clock, the period a tick must fit.",
    )
    fault_after: int = Field(
        default=10,
        ge=1,
        le=100_000,
        description="Bad states (stale, seq backwards, rejected) in a row before faulting.",
    )
    latch_posture: bool = Field(
        default=False,
        description="Hold the posture found at activation instead of the preset's q_desired.",
    )
    realtime: bool = Field(
        default=True,
        description="Ask for SCHED_FIFO, mlockall and a frozen GC for the loop (if permitted).",
    )
    change_timeout_s: float = Field(
        default=0.5,
        gt=0.0,
        le=5.0,
        description="How long a gains/limits set waits for the loop to apply it and handle a state.",
    )
    status_period_s: float = Field(
        default=1.0,
        ge=0.05,
        le=60.0,
        description="Status period, s; the contract's rate is 1 Hz (tests use shorter ones).",
    )
