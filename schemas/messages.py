"""The wire contract: one pydantic model per key expression (see docs/architecture.md).

Every model forbids extra fields and rejects NaN/Inf. Arrays are per joint in the order
S0 S1 E0 E1 W0 W1 W2. Units are SI: rad, rad/s, Nm, N, s.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Final, Literal, get_args

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, model_validator
from pydantic_core import InitErrorDetails

from schemas.codec import MAX_VIOLATIONS, Violation
from schemas.robot import (
    EFFORT_LIMIT,
    EFFORT_RATE_LIMIT,
    JOINT_SUFFIXES,
    N_JOINTS,
    NEUTRAL_POSE,
    POSITION_LOWER,
    POSITION_UPPER,
    STIFFNESS_HARD_CAP,
    VELOCITY_LIMIT,
)


def invalid(model: str, loc: tuple[str | int, ...], value: object, message: str) -> ValidationError:
    """A rule across fields broken, located at the field it is about (``k_max.3``), so every
    receiver (the codec's violations, the REST API) reads the field from ``loc``, never from
    the message."""
    error: InitErrorDetails = {
        "type": "value_error",
        "loc": loc,
        "input": value,
        "ctx": {"error": ValueError(message)},
    }
    return ValidationError.from_exception_data(model, [error])


SMOOTHING_S = 0.5
"""s, the default time constant of a gains change: 95 % of the way in 1.5 s, a K bound moved
from 5 to 200 Nm/rad changes by at most ~0.4 Nm/rad per 1 ms tick."""
Finite = Annotated[float, Field(allow_inf_nan=False)]
NonNegative = Annotated[float, Field(allow_inf_nan=False, ge=0.0)]


def _broadcast(value: Any) -> Any:
    """Accept a scalar for a per-joint vector: the paper gives several gains as one number."""
    if isinstance(value, int | float) and not isinstance(value, bool):
        return [float(value)] * N_JOINTS
    return value


Vec7 = Annotated[list[Finite], Field(min_length=N_JOINTS, max_length=N_JOINTS)]
"""Seven finite values, S0..W2."""
NonNegVec7 = Annotated[list[NonNegative], Field(min_length=N_JOINTS, max_length=N_JOINTS)]
PerJoint = Annotated[
    list[NonNegative],
    BeforeValidator(_broadcast),
    Field(min_length=N_JOINTS, max_length=N_JOINTS),
]
"""Seven non-negative values; a scalar is broadcast to all seven joints."""
Side = Literal["controller", "robot", "supervisor"]


class Model(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, validate_default=True)


class Message(Model):
    """Fields every streamed message carries."""

    seq: int = Field(ge=0, description="Per-publisher counter, +1 per message.")
    stamp_ns: int = Field(
        ge=0,
        description="Sender's UNIX epoch time in ns (time.time_ns()), comparable across hosts.",
    )


class JointState(Message):
    name: Annotated[list[str], Field(min_length=N_JOINTS, max_length=N_JOINTS)] = Field(
        description="The robot's own joint names in command order: its description's "
        "joint_names (Baxter left: left_s0 .. left_w2; the controller checks them at activation)."
    )
    position: Vec7 = Field(description="Joint angle q, rad.")
    velocity: Vec7 = Field(description="Joint velocity q_dot, rad/s.")
    effort: Vec7 = Field(description="Measured joint torque, Nm (what the joint actually applied).")
    sim_time: NonNegative | None = Field(
        default=None, description="Simulated time, s; set by robot_sim only."
    )

    @model_validator(mode="after")
    def _names_distinct(self) -> JointState:
        if len(set(self.name)) != len(self.name):
            raise invalid(
                "JointState", ("name",), self.name, f"name: joint names repeat in {self.name}"
            )
        return self


class JointCommand(Message):
    state_seq: int = Field(ge=0, description="seq of the JointState this command answers.")
    mode: Literal["torque"] = Field(default="torque", description="Only joint torque control.")
    effort: Vec7 = Field(
        description="Commanded joint torque, Nm, before the robot side's own saturation."
    )


class AdaptationState(Message):
    state_seq: int = Field(ge=0, description="seq of the JointState this tick used.")
    error: Vec7 = Field(description="Posture error e = q0 - q, rad.")
    error_rate: Vec7 = Field(description="Velocity error e_dot = qd0 - q_dot, rad/s.")
    sliding_error: Vec7 = Field(description="Sliding error eps = pi (e + delta e_dot), rad.")
    gamma: Vec7 = Field(description="Forgetting factor gamma = a / (1 + b |eps|), Nm/rad per tick.")
    feedforward: Vec7 = Field(description="Learned feedforward torque u, Nm.")
    stiffness: Vec7 = Field(description="Learned stiffness diag K, Nm/rad.")
    damping: Vec7 = Field(description="Damping diag D = eta sqrt(K), Nm s/rad.")
    torque: Vec7 = Field(
        description="Commanded torque tau = u + K e + D e_dot after saturation, Nm."
    )
    q_desired: Vec7 = Field(description="Posture q0 the law holds this tick, rad.")
    period_s: float = Field(
        default=0.001,
        gt=0.0,
        allow_inf_nan=False,
        description="Period this tick integrated K and u over, s (the paper's is 0.001).",
    )
    tank_level_j: Finite | None = Field(
        default=None, description="Energy tank level after this tick, J (null: no tank)."
    )
    tank_inflow_j: Finite | None = Field(
        default=None,
        description="Into the tank this tick, J: damping dissipation T sum D_prev e_dot^2, "
        "stiffness released 1/2 sum max(-dK, 0) e^2, feedforward taken T sum max(-u q_dot, 0).",
    )
    tank_outflow_j: Finite | None = Field(
        default=None,
        description="Out of the tank this tick, J: stiffening 1/2 sum max(dK, 0) e^2, "
        "feedforward injected T sum max(u q_dot, 0).",
    )


class Tank(Model):
    """The energy tank (Ferraguti, Secchi, Fantuzzi, ICRA 2013): a passivity monitor.

    It stores the energy the damping dissipates; stiffening (1/2 e^T dK e) and energy the
    feedforward injects (u . q_dot) are paid from it, so the controller never hands the arm
    more energy than it took from it plus ``initial_j`` (docs/controller.md "Energy tank")."""

    capacity_j: float = Field(
        default=50.0, gt=0.0, le=1000.0, allow_inf_nan=False, description="Most it holds, J."
    )
    initial_j: float = Field(
        default=50.0, ge=0.0, allow_inf_nan=False, description="Level at start and re-arm, J."
    )
    floor_j: float = Field(
        default=0.5,
        ge=0.0,
        allow_inf_nan=False,
        description="Below this K may not rise and the feedforward may not inject, J.",
    )

    @model_validator(mode="after")
    def _ordered(self) -> Tank:
        if not self.floor_j <= self.initial_j <= self.capacity_j:
            raise ValueError(
                f"tank: need floor_j <= initial_j <= capacity_j; got {self.floor_j}, "
                f"{self.initial_j}, {self.capacity_j}"
            )
        return self


class Gains(Model):
    """Gains of the biomimetic law (Algorithm 1). Increments are per 1 ms tick (the paper's
    period); the controller scales them to its own (docs/controller.md)."""

    pi: float = Field(gt=0.0, allow_inf_nan=False, description="Sliding-error gain pi, 1.")
    delta: NonNegative = Field(description="Velocity weight delta in eps = pi(e + delta e_dot), s.")
    alpha: PerJoint = Field(description="Feedforward learning rate alpha, Nm/rad per tick.")
    beta: PerJoint = Field(description="Stiffness learning rate beta, Nm/rad^2 per tick.")
    a: NonNegative = Field(
        description="Forgetting numerator a in gamma = a/(1+b|eps|), Nm/rad per tick."
    )
    b: NonNegative = Field(description="Forgetting shape b in gamma = a/(1+b|eps|), 1/rad.")
    eta: PerJoint = Field(description="Damping ratio eta in D = eta sqrt(K), sqrt(kg m^2).")
    k_min: PerJoint = Field(description="Lower stiffness bound K_min, Nm/rad.")
    k_max: PerJoint = Field(
        description=f"Upper stiffness bound K_max, Nm/rad (at most {STIFFNESS_HARD_CAP})."
    )
    q_desired: Vec7 | None = Field(
        default=list(NEUTRAL_POSE),
        description="Desired posture q0, rad; null latches the posture at activation.",
    )
    qd_desired: Vec7 = Field(default=[0.0] * N_JOINTS, description="Desired velocity qd0, rad/s.")
    revision: int = Field(default=0, ge=0, description="Revision, +1 per accepted change.")
    expected_revision: int | None = Field(
        default=None,
        ge=0,
        description="On a set: refuse unless the current revision equals this (optimistic lock).",
    )
    smoothing_s: float = Field(
        default=SMOOTHING_S,
        ge=0.05,
        le=10.0,
        allow_inf_nan=False,
        description="Time constant of the first-order filter that moves K bounds, alpha, beta, "
        "eta and q_desired to a set's values, s (q_desired also at most 0.25 rad/s).",
    )
    tank: Tank | None = Field(
        default=None,
        description="The energy tank (passivity monitor); null: off (the paper's presets).",
    )
    immediate: bool = Field(
        default=False,
        description="On a set: take K bounds, alpha, beta, eta at once, q_desired at once within "
        "0.1 rad (else walked at 0.25 rad/s): for experiments. Never stored.",
    )

    @model_validator(mode="after")
    def _check_ranges(self) -> Gains:
        for i, (lo, hi) in enumerate(zip(self.k_min, self.k_max, strict=True)):
            if lo > hi:
                raise invalid(
                    "Gains",
                    ("k_min", i),
                    lo,
                    f"k_min[{i}]={lo} exceeds k_max[{i}]={hi}: need k_min <= k_max",
                )
            if hi > STIFFNESS_HARD_CAP:
                raise invalid(
                    "Gains",
                    ("k_max", i),
                    hi,
                    f"k_max[{i}]={hi} exceeds the hard cap {STIFFNESS_HARD_CAP} Nm/rad",
                )
        if self.q_desired is not None:
            for i, q in enumerate(self.q_desired):
                if not POSITION_LOWER[i] <= q <= POSITION_UPPER[i]:
                    raise invalid(
                        "Gains",
                        ("q_desired", i),
                        q,
                        f"q_desired[{i}]={q} is outside joint {JOINT_SUFFIXES[i]} limits "
                        f"[{POSITION_LOWER[i]}, {POSITION_UPPER[i]}] rad",
                    )
        return self


class JointGains(Model):
    """The law's per-joint gains in force on a tick: a set's values are reached through the
    smoothing filter (``Gains.smoothing_s``), so for a while they lie between old and new."""

    alpha: NonNegVec7 = Field(description="Feedforward learning rate alpha, Nm/rad per 1 ms.")
    beta: NonNegVec7 = Field(description="Stiffness learning rate beta, Nm/rad^2 per 1 ms.")
    eta: NonNegVec7 = Field(description="Damping ratio eta, sqrt(kg m^2).")
    k_min: NonNegVec7 = Field(description="Lower stiffness bound, Nm/rad.")
    k_max: NonNegVec7 = Field(description="Upper stiffness bound, Nm/rad.")
    q_desired: Vec7 | None = Field(description="Posture q0, rad (null: none latched yet).")


class SafetyLimits(Model):
    """Limits every safety layer enforces; never above the robot model's hard caps."""

    effort_max: NonNegVec7 = Field(
        default=list(EFFORT_LIMIT),
        description="Torque saturation per joint, Nm (> 0, at most 50 S0-E1 / 15 W0-W2).",
    )
    effort_rate_max: NonNegVec7 = Field(
        default=list(EFFORT_RATE_LIMIT),
        description="How fast a commanded torque may change per joint, Nm/s (> 0, at most 1000).",
    )
    position_min: Vec7 = Field(default=list(POSITION_LOWER), description="Lower joint angle, rad.")
    position_max: Vec7 = Field(default=list(POSITION_UPPER), description="Upper joint angle, rad.")
    velocity_max: NonNegVec7 = Field(
        default=list(VELOCITY_LIMIT),
        description="Joint speed above which the robot side damps (safe mode), rad/s.",
    )
    command_timeout_s: float = Field(
        default=0.02,
        ge=0.002,
        le=1.0,
        allow_inf_nan=False,
        description="Robot side enters safe mode without a fresh command for this long, s.",
    )
    state_timeout_s: float = Field(
        default=0.05,
        ge=0.002,
        le=1.0,
        allow_inf_nan=False,
        description="Controller stops commanding from a state older than this, s.",
    )
    revision: int = Field(default=0, ge=0, description="Revision set by whoever proposes it.")

    @model_validator(mode="after")
    def _check_caps(self) -> SafetyLimits:
        for i in range(N_JOINTS):
            name = JOINT_SUFFIXES[i]
            if not 0.0 < self.effort_max[i] <= EFFORT_LIMIT[i]:
                raise invalid(
                    "SafetyLimits",
                    ("effort_max", i),
                    self.effort_max[i],
                    f"effort_max[{i}]={self.effort_max[i]} must be in (0, {EFFORT_LIMIT[i]}] Nm "
                    f"for joint {name}",
                )
            if not 0.0 < self.effort_rate_max[i] <= EFFORT_RATE_LIMIT[i]:
                raise invalid(
                    "SafetyLimits",
                    ("effort_rate_max", i),
                    self.effort_rate_max[i],
                    f"effort_rate_max[{i}]={self.effort_rate_max[i]} must be in "
                    f"(0, {EFFORT_RATE_LIMIT[i]}] Nm/s for joint {name}",
                )
            if not 0.0 < self.velocity_max[i] <= VELOCITY_LIMIT[i]:
                raise invalid(
                    "SafetyLimits",
                    ("velocity_max", i),
                    self.velocity_max[i],
                    f"velocity_max[{i}]={self.velocity_max[i]} must be in (0, {VELOCITY_LIMIT[i]}] "
                    f"rad/s for joint {name}",
                )
            lo, hi = self.position_min[i], self.position_max[i]
            if not POSITION_LOWER[i] <= lo < hi <= POSITION_UPPER[i]:
                raise invalid(
                    "SafetyLimits",
                    ("position_min", i),
                    lo,
                    f"position_min[{i}]={lo}, position_max[{i}]={hi} must satisfy "
                    f"{POSITION_LOWER[i]} <= min < max <= {POSITION_UPPER[i]} rad for joint {name}",
                )
        return self


class EStop(Message):
    engaged: bool = Field(description="True stops every motor command; latched until a reset.")
    reason: str = Field(default="", max_length=200, description="Why, for the audit trail.")
    source: str = Field(default="operator", max_length=64, description="Who sent it.")


class Vec3(Model):
    x: Finite = 0.0
    y: Finite = 0.0
    z: Finite = 0.0


ScenarioName = Literal["none", "disturbance", "sawing"]
"""The simulator's scenarios: the paper's two tasks, or none (no partner)."""
SCENARIOS: Final[tuple[ScenarioName, ...]] = get_args(ScenarioName)


class ScenarioState(Message):
    scenario: ScenarioName
    phase: str = Field(
        max_length=32, description="Scenario phase, e.g. idle, shaking, pull, relax."
    )
    sim_time: NonNegative = Field(description="Simulated time, s.")
    force: Vec3 = Field(description="Partner force on the arm, N, world frame.")
    point: Vec3 = Field(description="Where the force acts, m, world frame.")
    link: str = Field(max_length=64, description="Link the force acts on.")
    saw_position: Finite | None = Field(
        default=None, description="Saw displacement along its cut line from the start, m."
    )
    cycle: int | None = Field(default=None, ge=0, description="Completed sawing cycles.")
    perturbation_active: bool = Field(default=False, description="An external perturb is running.")


class Perturbation(Message):
    link: str = Field(
        max_length=64, description="Robot link the wrench acts on, e.g. left_lower_forearm."
    )
    force: Vec3 = Field(description="Force at the link origin, N, world frame (|f| <= 200 N).")
    torque: Vec3 = Field(
        default_factory=Vec3, description="Torque, Nm, world frame (|t| <= 50 Nm)."
    )
    duration_s: float = Field(gt=0.0, le=10.0, allow_inf_nan=False, description="How long, s.")

    @model_validator(mode="after")
    def _bounded(self) -> Perturbation:
        if math.hypot(self.force.x, self.force.y, self.force.z) > 200.0:
            raise invalid(
                "Perturbation", ("force",), self.force, "force: magnitude must be <= 200 N"
            )
        if math.hypot(self.torque.x, self.torque.y, self.torque.z) > 50.0:
            raise invalid(
                "Perturbation", ("torque",), self.torque, "torque: magnitude must be <= 50 Nm"
            )
        return self


class Ack(Model):
    """Reply to an accepted set on a queryable."""

    side: Side = Field(description="Which process applied it.")
    revision: int | None = Field(default=None, ge=0, description="Revision now in force.")
    applied_at_state_seq: int | None = Field(
        default=None, ge=0, description="First JointState seq handled with the change in force."
    )
    gains_applied: JointGains | None = Field(
        default=None,
        description="Gains set: the law's gains on that first state (the start of the filter).",
    )


class LimitsReport(Model):
    """Reply to a get on the limits queryable: each side reports its own."""

    side: Side
    limits: SafetyLimits


class EStopReport(Model):
    """Reply to a get on the e-stop queryable: each side reports its latched state."""

    side: Side
    engaged: bool
    reason: str = Field(default="", max_length=200)
    source: str = Field(default="", max_length=64)


ErrorCode = Literal[
    "malformed",
    "validation",
    "revision_conflict",
    "refused",
    "internal",
    "unstable",
]
"""A side's refusal of a set query (``ErrorReply.error``)."""

ApiErrorCode = Literal[
    "validation",
    "unauthorized",
    "forbidden",
    "not_found",
    "revision_conflict",
    "refused",
    "unavailable",
    "partial_ack",
    "too_large",
    "not_allowed",
    "internal",
]
"""The supervisor's REST API errors (``ApiError.error``)."""


class ErrorReply(Model):
    """Payload of a Zenoh error reply: a refusal that names the rule."""

    error: ErrorCode
    detail: str = Field(max_length=4000)
    side: Side | None = None
    field: str | None = Field(
        default=None,
        max_length=64,
        description="The field the refused rule is about, dotted (eta.6: joint W2's eta).",
    )
    violations: list[Violation] = Field(
        default_factory=list,
        max_length=MAX_VIOLATIONS,
        description="For a validation refusal: each broken rule with its field and error type.",
    )
