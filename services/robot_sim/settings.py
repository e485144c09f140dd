"""Simulator settings (env prefix BIOIMP_, CLI flags override)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import ClassVar

from pydantic import Field, model_validator

from bioimp.runtime.settings import ServiceSettings
from schemas.description import BaxterArms
from schemas.messages import ScenarioName
from schemas.status import SimClock


class SimSettings(ServiceSettings):
    renamed: ClassVar[Mapping[str, str]] = {
        "rate": "rate_hz",
        "duration": "duration_s",
        "saw_frequency": "saw_frequency_hz",
        "lockstep_timeout": "lockstep_timeout_s",
    }

    scenario: ScenarioName = Field(default="none", description="The simulated human partner.")
    clock: SimClock = Field(
        default="realtime",
        description="realtime: 1 kHz on the wall clock; lockstep: step once per answered state.",
    )
    rate_hz: float = Field(
        default=1000.0,
        ge=50.0,
        le=5000.0,
        description="Control rate, Hz: one state per period; the physics steps at most 1 ms.",
    )
    duration_s: float | None = Field(
        default=None, gt=0.0, description="Stop after this much simulated time, s (default: run)."
    )
    seed: int = Field(
        default=0, ge=0, le=2**32 - 1, description="Seed of the partner's randomness."
    )
    gui: bool = Field(default=False, description="Open pybullet's window (default DIRECT).")
    gravity_compensation: bool = Field(
        default=True, description="Add the model's gravity torque on its own channel, like Baxter."
    )
    saw_frequency_hz: float = Field(
        default=0.5, ge=0.05, le=5.0, description="Sawing cycles per second, Hz."
    )
    effects: str = Field(
        default="none",
        max_length=200,
        description="Non-ideal arm and partner: all, none, or a comma list of "
        "friction,rotor,lag,encoder,delay,gravity_model,partner (docs/robot_sim.md).",
    )
    lockstep_timeout_s: float = Field(
        default=1.0,
        gt=0.0,
        le=10.0,
        description="Lockstep: wall-clock wait for the command of a state before it counts as missed, s.",
    )
    model: str = Field(
        default="baxter-left",
        min_length=1,
        max_length=500,
        description="The arm: a bioimp.arm.models name (baxter-left, baxter-right, panda, ...) "
        "or a PATH.urdf; sawing needs baxter-left.",
    )
    robots: BaxterArms | None = Field(
        default=None,
        description="Both Baxter arms in one world, each its own robot id of the same name: "
        "baxter-left,baxter-right (replaces robot and model; scenario none or disturbance).",
    )

    @model_validator(mode="after")
    def _robots_alone(self) -> SimSettings:
        if self.robots is not None:
            if given := {"robot", "model"} & self.model_fields_set:
                raise ValueError(f"robots names the robot ids and models: drop {sorted(given)}")
            if self.scenario == "sawing" or self.effects != "none":
                raise ValueError("robots: scenario none or disturbance, effects none")
        return self
