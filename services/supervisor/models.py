"""Models of the REST API (the bus messages themselves come from ``schemas``)."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from schemas.access import Role
from schemas.messages import (
    Ack,
    AdaptationState,
    ApiErrorCode,
    EStopReport,
    Gains,
    JointGains,
    JointState,
    NonNegative,
    PerJoint,
    SafetyLimits,
    Tank,
    Vec,
)
from schemas.presets import preset
from schemas.status import ControllerStatus, RobotStatus


class ApiModel(BaseModel):
    model_config = ConfigDict(extra="forbid")


class FieldError(ApiModel):
    field: str = Field(description="Body field (dotted: `k_max.3` is joint 3), or a header name.")
    message: str
    type: str = Field(description="Pydantic error type, e.g. `less_than_equal`, `value_error`.")


class ApiError(ApiModel):
    """Every error response has this shape."""

    error: ApiErrorCode
    detail: str
    fields: list[FieldError] = Field(
        default_factory=list, description="On 422: one entry per invalid field."
    )
    sides: dict[str, str] = Field(
        default_factory=dict,
        description="On a write that needs acks: what each side did (acked, no reply, refused: ..., "
        "rolled back).",
    )
    current_revision: int | None = Field(
        default=None, description="On 409: the revision now in force at the controller."
    )

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "error": "validation",
                    "detail": "1 invalid field",
                    "fields": [
                        {
                            "field": "k_max",
                            "message": "k_max[0]=900.0 exceeds the hard cap 500.0 Nm/rad",
                            "type": "value_error",
                        }
                    ],
                    "sides": {},
                    "current_revision": None,
                }
            ]
        },
    )


class GainsPatch(ApiModel):
    """Any subset of the gains; the rest is kept from the controller's current gains."""

    pi: float | None = Field(default=None, gt=0.0, allow_inf_nan=False)
    delta: NonNegative | None = None
    alpha: PerJoint | None = None
    beta: PerJoint | None = None
    a: NonNegative | None = None
    b: NonNegative | None = None
    eta: PerJoint | None = None
    k_min: PerJoint | None = None
    k_max: PerJoint | None = None
    q_desired: Vec | None = Field(
        default=None, description="Give `null` explicitly to latch the posture at activation."
    )
    qd_desired: Vec | None = None
    smoothing_s: float | None = Field(default=None, ge=0.05, le=10.0, allow_inf_nan=False)
    tank: Tank | None = Field(
        default=None, description="The energy tank; give `null` explicitly to switch it off."
    )
    immediate: bool | None = Field(
        default=None, description="true: no smoothing for this change (experiments)."
    )

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"examples": [{"k_max": 150.0}, {"alpha": [5, 5, 5, 5, 4, 4, 4]}]},
    )


class GainsApplied(ApiModel):
    revision: int = Field(description="Revision the controller acknowledged (also the new ETag).")
    applied_at_state_seq: int | None = Field(
        description="First JointState seq the controller handled with these gains."
    )
    gains: Gains
    gains_applied: JointGains | None = Field(
        default=None,
        description="The law's per-joint gains on that first state: where the smoothing filter "
        "starts from on its way to `gains` (time constant `gains.smoothing_s`).",
    )
    audit_id: int


class LimitsView(ApiModel):
    accepted: SafetyLimits | None = Field(
        description="The last limits both sides acknowledged through this supervisor."
    )
    sides: dict[str, SafetyLimits | None] = Field(
        description="What the controller and the robot side report now (null: no reply)."
    )
    consistent: bool = Field(description="Both sides answered and report the same limits.")


class LimitsApplied(ApiModel):
    revision: int
    acks: dict[str, Ack]
    limits: SafetyLimits
    audit_id: int


class EStopRequest(ApiModel):
    reason: str = Field(default="", max_length=200, description="Why, for the audit trail.")

    model_config = ConfigDict(
        extra="forbid", json_schema_extra={"examples": [{"reason": "operator pressed e-stop"}]}
    )


class EStopLatch(ApiModel):
    engaged: bool
    reason: str = ""
    source: str = ""
    since: datetime | None = Field(default=None, description="When it last changed.")


class EStopView(ApiModel):
    supervisor: EStopLatch = Field(description="The supervisor's own latch.")
    sides: dict[str, EStopReport | None] = Field(
        description="What the controller and the robot side report now (null: no reply)."
    )


class EStopEngaged(ApiModel):
    engaged: Literal[True] = True
    seq: int
    stamp_ns: int
    audit_id: int


class EStopReset(ApiModel):
    engaged: Literal[False] = False
    acks: dict[str, Ack]
    audit_id: int


class EStopAllEntry(ApiModel):
    seq: int = Field(description="Seq of the EStop published for this robot.")
    audit_id: int
    sides: dict[str, str] = Field(
        description="What the controller and the robot side answered the engage: acked, "
        "no reply, refused: ..."
    )
    acknowledged: bool = Field(description="Both enforcing sides acknowledged the engage.")


class EStopAllEngaged(ApiModel):
    engaged: Literal[True] = True
    robots: dict[str, EStopAllEntry] = Field(
        description="Every robot the supervisor knows, engaged (published and latched here) "
        "whether or not its sides answered."
    )


class DescriptionView(ApiModel):
    """The robot side's ``RobotDescription`` without the URDF text (its hash says which)."""

    model: str
    n: int = Field(description="Joint count: the length of every per-joint vector.")
    joint_names: list[str] = Field(description="The joints in command order.")
    position_min: list[float] = Field(description="rad, per joint.")
    position_max: list[float] = Field(description="rad, per joint.")
    velocity_max: list[float] = Field(description="rad/s, per joint.")
    effort_max: list[float] = Field(description="Nm, per joint.")
    default_posture: list[float] = Field(description="rad, per joint.")
    gravity_compensated: bool
    tool_frame: str | None
    urdf_sha256: str


class RobotSummary(ApiModel):
    robot: str
    services: dict[str, bool] = Field(description="Liveliness of each service of this robot.")


class RobotOverview(ApiModel):
    robot: str
    services: dict[str, bool]
    controller: ControllerStatus | None = Field(description="Latest 1 Hz controller status.")
    robot_side: RobotStatus | None = Field(description="Latest 1 Hz robot side status.")
    estop: EStopLatch
    gains_revision: int | None = Field(description="Revision of the last accepted gains.")
    limits_revision: int | None = Field(description="Revision of the last accepted limits.")


class Telemetry(ApiModel):
    robot: str
    joint_state: JointState | None
    adaptation: AdaptationState | None


class AuditEntry(ApiModel):
    id: int
    at: datetime
    who: str = Field(description="Token name, or `supervisor` for its own reconciliation.")
    robot: str
    action: str = Field(description="e.g. gains.put, gains.patch, limits.put, estop.engage.")
    before: Any = None
    after: Any = None
    result: str = Field(description="applied, refused, unavailable, rolled_back, restored, ...")
    detail: str = ""
    applied: Any = Field(
        default=None,
        description="Gains writes: the law's per-joint gains when the controller acknowledged "
        "(`after` is the target they move to).",
    )


class Health(ApiModel):
    status: Literal["ok", "degraded"]
    zenoh: bool = Field(description="The Zenoh session is open.")
    uptime_s: float
    robots: list[str]


GAINS_EXAMPLES: dict[str, Any] = {
    name: {"summary": f"The paper's {name} preset", "value": preset(name).model_dump()}
    for name in ("sawing", "disturbance")
}
LIMITS_EXAMPLE: dict[str, Any] = {
    "defaults": {
        "summary": "The robot model's hard caps",
        "value": SafetyLimits().model_dump(),
    },
    "gentle": {
        "summary": "Lower torque ceilings for a first run",
        "value": SafetyLimits(effort_max=[20, 20, 20, 20, 5, 5, 5]).model_dump(),
    },
}


class TokenHolder(ApiModel):
    """A token in force, without its secret."""

    name: str = Field(description="The holder: what the audit log's `who` records.")
    role: Role
    source: str = Field(description='"settings" (BIOIMP_TOKENS) or the token file it is from.')
