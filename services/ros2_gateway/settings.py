"""ROS 2 gateway settings (env prefix BIOIMP_, CLI flags override); no rclpy here (the CLI
imports this module to build its parser)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from bioimp.runtime.settings import ServiceSettings
from schemas.robot import joint_names


class Ros2GatewaySettings(ServiceSettings):
    namespace: str = Field(
        default="", pattern=r"^(/[A-Za-z][A-Za-z0-9_]*)*$",
        description="Prefix of every ROS topic, e.g. /fr3 for /fr3/joint_states ('' = none).",
    )  # fmt: skip
    controller: str = Field(
        default="effort_controller", pattern=r"^[A-Za-z][A-Za-z0-9_]*$",
        description="The forward effort controller: efforts go to /<controller>/commands.",
    )  # fmt: skip
    joints: list[str] = Field(
        default_factory=lambda: list(joint_names("left")), min_length=7, max_length=7,
        description="The arm's joints bioimp drives, in the contract's S0..W2 order; the "
        "robot description must hold them (states are matched by name, others filtered).",
    )  # fmt: skip
    command_joints: list[str] = Field(
        default_factory=list,
        description="The forward controller's `joints` parameter, in its order ([] = the "
        "URDF's order, as ros2_control configurations usually list them).",
    )
    ros_domain_id: int | None = Field(
        default=None, ge=0, le=232, description="ROS domain (default $ROS_DOMAIN_ID, else 0)."
    )
    state_reliability: Literal["best_effort", "reliable"] = Field(
        default="best_effort",
        description="QoS of /joint_states: best_effort takes the newest, reliable queues.",
    )
    state_rate_hint_hz: float = Field(
        default=100.0, gt=0.0, le=2000.0,
        description="Expected /joint_states rate, Hz: a state counts as fresh for "
        "max(state_timeout_s, 5 periods).",
    )  # fmt: skip
    gravity_compensation: bool = Field(
        default=True,
        description="The arm's effort interface compensates gravity (reported in RobotStatus; "
        "zero effort, the safe state here, only floats the arm if it does).",
    )
    node_name: str = Field(
        default="bioimp_gateway", pattern=r"^[A-Za-z][A-Za-z0-9_]*$", description="ROS node name."
    )
