"""Gateway settings (env prefix BIOIMP_, CLI flags override; ROS_MASTER_URI is honoured too)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import ClassVar

from pydantic import Field, field_validator, model_validator

from bioimp.runtime.settings import ServiceSettings
from schemas.description import BaxterArms
from schemas.robot import Side

DEFAULT_MASTER = "http://localhost:11311"


def side_of(arm: str) -> Side:
    """baxter-left -> left (the names of BAXTER_ARMS)."""
    return "right" if arm == "baxter-right" else "left"


def default_master_uri() -> str:
    return os.environ.get("ROS_MASTER_URI") or DEFAULT_MASTER


class GatewaySettings(ServiceSettings):
    renamed: ClassVar[Mapping[str, str]] = {"state_rate_hint": "state_rate_hint_hz"}

    side: Side = Field(
        default="left",
        description="Which Baxter arm: topics /robot/limb/<side>/..., joints <side>_s0..",
    )
    ros_master_uri: str = Field(
        default_factory=default_master_uri,
        description="The ROS master (Baxter's), e.g. http://011502P0001.local:11311.",
    )
    suppress_gravity_compensation: bool = Field(
        default=False,
        description=(
            "Turn Baxter's built-in gravity compensation off while commanding torques (Empty on "
            "suppress_gravity_compensation at 20 Hz). Off by default: the law's feedforward "
            "then only learns what the robot's own model misses."
        ),
    )
    state_rate_hint_hz: float = Field(
        default=100.0,
        gt=0.0,
        le=2000.0,
        description=(
            "Expected /robot/joint_states rate, Hz (Baxter's SDK default 100). A robot state "
            "counts as fresh for max(state_timeout_s, 5 periods); the measured rate is "
            "compared with it in the log."
        ),
    )
    node_name: str = Field(
        default="bioimp_gateway", pattern=r"^[A-Za-z][A-Za-z0-9_]*$", description="ROS node name."
    )

    robots: BaxterArms | None = Field(
        default=None,
        description=(
            "Both arms of one Baxter, each its own robot id: baxter-left,baxter-right (replaces "
            "robot and side). One ROS node; each arm has its own topics, limits, watchdog and "
            "e-stop latch; Baxter's stop, reset and enable are the whole robot's."
        ),
    )

    @model_validator(mode="after")
    def _robots_alone(self) -> GatewaySettings:
        if self.robots is not None and (given := {"robot", "side"} & self.model_fields_set):
            raise ValueError(f"robots names the robot ids and arms: drop {sorted(given)}")
        return self

    @property
    def limbs(self) -> tuple[tuple[Side, str], ...]:
        """(side, robot id) of each arm served, in the order given."""
        if self.robots is None:
            return ((self.side, self.robot),)
        return tuple((side_of(arm), arm) for arm in self.robots.split(","))

    @field_validator("ros_master_uri")
    @classmethod
    def _is_http(cls, value: str) -> str:
        if not value.startswith("http://"):
            raise ValueError(f"{value!r} is not a ROS master URI like http://HOST:11311")
        return value
