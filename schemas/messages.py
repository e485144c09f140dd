"""The wire contract: one pydantic model per key expression (see docs/architecture.md).

Every model forbids extra fields and rejects NaN/Inf. Arrays are per joint, in the command
order of the robot the message is for (its description's ``joint_names``; Baxter's S0 S1 E0
E1 W0 W1 W2), all of one message the same length n. A receiver checks n against the
robot's description (``schemas.description``). Units are SI: rad, rad/s, Nm, N, s.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, ClassVar, Final, Literal, get_args

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, model_validator
from pydantic_core import InitErrorDetails

from schemas.codec import MAX_VIOLATIONS, Violation
from schemas.robot import (
    EFFORT_LIMIT,
    EFFORT_RATE_HARD_CAP,
    EFFORT_RATE_LIMIT,
    MAX_JOINTS,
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
        return [float(value)]
    return value


Vec = Annotated[list[Finite], Field(min_length=1, max_length=MAX_JOINTS)]
"""One finite value per joint of the robot (n of them)."""
NonNegVec = Annotated[list[NonNegative], Field(min_length=1, max_length=MAX_JOINTS)]
PerJoint = Annotated[
    list[NonNegative],
    BeforeValidator(_broadcast),
    Field(min_length=1, max_length=MAX_JOINTS),
]
"""One non-negative value per joint; a scalar (one value) stands for every joint."""
Side = Literal["controller", "robot", "supervisor"]


class Model(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, validate_default=True)

    per_joint: ClassVar[tuple[str, ...]] = ()
    """The fields that hold one value per joint: all of one message have the same length."""

    @model_validator(mode="after")
    def _one_robot(self) -> Any:
        n, first = 0, ""
        for name in self.per_joint:
            vector = getattr(self, name)
            if vector is None:
                continue
            if not n:
                n, first = len(vector), name
            elif len(vector) != n:
                raise invalid(
                    type(self).__name__,
                    (name,),
                    vector,
                    f"{name}: {len(vector)} values but {first} has {n}: every per-joint "
                    "vector of a message is for the same robot's n joints",
                )
        return self


class Message(Model):
    """Fields every streamed message carries."""

    seq: int = Field(ge=0, description="Per-publisher counter, +1 per message.")
    stamp_ns: int = Field(
        ge=0,
        description="Sender's UNIX epoch time in ns (time.time_ns()), comparable across hosts.",
    )


class JointState(Message):
    per_joint: ClassVar = ("name", "position", "velocity", "effort")

    name: Annotated[list[str], Field(min_length=1, max_length=MAX_JOINTS)] = Field(
        description="The robot's own joint names in command order: its description's "
        "joint_names (Baxter left: left_s0 .. left_w2; the controller checks them at activation)."
    )
    position: Vec = Field(description="Joint angle q, rad.")
    velocity: Vec = Field(description="Joint velocity q_dot, rad/s.")
    effort: Vec = Field(description="Measured joint torque, Nm (what the joint actually applied).")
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
    effort: Vec = Field(
        description="Commanded joint torque, Nm, before the robot side's own saturation."
    )


class AdaptationState(Message):
    per_joint: ClassVar = (
        "error", "error_rate", "sliding_error", "gamma", "feedforward", "stiffness", "damping",
        "torque", "q_desired",
    )  # fmt: skip

    state_seq: int = Field(ge=0, description="seq of the JointState this tick used.")
    error: Vec = Field(description="Posture error e = q0 - q, rad.")
    error_rate: Vec = Field(description="Velocity error e_dot = qd0 - q_dot, rad/s.")
    sliding_error: Vec = Field(description="Sliding error eps = pi (e + delta e_dot), rad.")
    gamma: Vec = Field(description="Forgetting factor gamma = a / (1 + b |eps|), Nm/rad per tick.")
    feedforward: Vec = Field(description="Learned feedforward torque u, Nm.")
    stiffness: Vec = Field(description="Learned stiffness diag K, Nm/rad.")
    damping: Vec = Field(description="Damping diag D = eta sqrt(K), Nm s/rad.")
    torque: Vec = Field(
        description="Commanded torque tau = u + K e + D e_dot after saturation, Nm."
    )
    q_desired: Vec = Field(description="Posture q0 the law holds this tick, rad.")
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
    q_desired: Vec | None = Field(
        default=list(NEUTRAL_POSE),
        description="Desired posture q0, rad (n values, within the arm's joint range); null "
        "latches the posture at activation. The default is Baxter's neutral pose.",
    )
    qd_desired: Vec = Field(
        default=[0.0], description="Desired velocity qd0, rad/s (one value: every joint)."
    )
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

    broadcast: ClassVar = ("alpha", "beta", "eta", "k_min", "k_max", "qd_desired")
    """Per-joint fields where one value stands for every joint; q_desired has n values."""

    @property
    def n(self) -> int:
        """The joint count these gains are for (1: every vector is one value for all)."""
        vectors = [len(getattr(self, f)) for f in self.broadcast]
        return max(vectors + ([len(self.q_desired)] if self.q_desired is not None else []))

    def for_joints(self, n: int) -> Gains:
        """These gains with every per-joint vector n long (one value repeated); a
        ValidationError at the field whose length is neither 1 nor n (q_desired: not n)."""
        update: dict[str, list[float]] = {}
        for name in self.broadcast:
            vector = getattr(self, name)
            if len(vector) == 1 and n != 1:
                update[name] = vector * n
            elif len(vector) != n:
                raise invalid(
                    "Gains", (name,), vector, f"{name}: {len(vector)} values for {n} joints"
                )
        if self.q_desired is not None and len(self.q_desired) != n:
            raise invalid(
                "Gains", ("q_desired",), self.q_desired,
                f"q_desired: {len(self.q_desired)} values for {n} joints",
            )  # fmt: skip
        return self.model_copy(update=update) if update else self

    @model_validator(mode="after")
    def _check_ranges(self) -> Gains:
        n = self.n
        for name in (*self.broadcast, "q_desired"):
            vector = getattr(self, name)
            if vector is not None and len(vector) not in ((n,) if name == "q_desired" else (1, n)):
                raise invalid(
                    "Gains", (name,), vector,
                    f"{name}: {len(vector)} values, the gains are for {n} joints (one value "
                    "stands for every joint, but not in q_desired)",
                )  # fmt: skip
        for i in range(n):
            lo_at, hi_at = i % len(self.k_min), i % len(self.k_max)  # one value: index 0
            lo, hi = self.k_min[lo_at], self.k_max[hi_at]
            if lo > hi:
                raise invalid(
                    "Gains",
                    ("k_min", lo_at),
                    lo,
                    f"k_min[{lo_at}]={lo} exceeds k_max[{hi_at}]={hi}: need k_min <= k_max",
                )
            if hi > STIFFNESS_HARD_CAP:
                raise invalid(
                    "Gains",
                    ("k_max", hi_at),
                    hi,
                    f"k_max[{hi_at}]={hi} exceeds the hard cap {STIFFNESS_HARD_CAP} Nm/rad",
                )
        return self


class JointGains(Model):
    """The law's per-joint gains in force on a tick: a set's values are reached through the
    smoothing filter (``Gains.smoothing_s``), so for a while they lie between old and new."""

    per_joint: ClassVar = ("alpha", "beta", "eta", "k_min", "k_max", "q_desired")

    alpha: NonNegVec = Field(description="Feedforward learning rate alpha, Nm/rad per 1 ms.")
    beta: NonNegVec = Field(description="Stiffness learning rate beta, Nm/rad^2 per 1 ms.")
    eta: NonNegVec = Field(description="Damping ratio eta, sqrt(kg m^2).")
    k_min: NonNegVec = Field(description="Lower stiffness bound, Nm/rad.")
    k_max: NonNegVec = Field(description="Upper stiffness bound, Nm/rad.")
    q_desired: Vec | None = Field(description="Posture q0, rad (null: none latched yet).")


class SafetyLimits(Model):
    """Limits every safety layer enforces; never above the arm's hard caps. The defaults are
    Baxter's caps (the contract's arm); another arm starts from its description's
    (``RobotDescription.limits``), and every side refuses limits above its arm's
    (``RobotDescription.check_limits``)."""

    per_joint: ClassVar = (
        "effort_max", "effort_rate_max", "position_min", "position_max", "velocity_max"
    )  # fmt: skip

    effort_max: NonNegVec = Field(
        default=list(EFFORT_LIMIT),
        description="Torque saturation per joint, Nm (> 0, at most the arm's effort limit: "
        "Baxter 50 S0-E1 / 15 W0-W2).",
    )
    effort_rate_max: NonNegVec = Field(
        default=list(EFFORT_RATE_LIMIT),
        description="How fast a commanded torque may change per joint, Nm/s "
        f"(> 0, at most {EFFORT_RATE_HARD_CAP:.0f}).",
    )
    position_min: Vec = Field(
        default=list(POSITION_LOWER), description="Lower joint angle, rad (within the arm's)."
    )
    position_max: Vec = Field(
        default=list(POSITION_UPPER), description="Upper joint angle, rad (within the arm's)."
    )
    velocity_max: NonNegVec = Field(
        default=list(VELOCITY_LIMIT),
        description="Joint speed above which the robot side damps (safe mode), rad/s "
        "(> 0, at most the arm's).",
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
        """The rules of any arm; the arm's own caps are its description's to check."""
        for i in range(len(self.effort_max)):
            if not self.effort_max[i] > 0.0:
                raise invalid(
                    "SafetyLimits", ("effort_max", i), self.effort_max[i],
                    f"effort_max[{i}]={self.effort_max[i]} must be > 0 Nm",
                )  # fmt: skip
            if not 0.0 < self.effort_rate_max[i] <= EFFORT_RATE_HARD_CAP:
                raise invalid(
                    "SafetyLimits", ("effort_rate_max", i), self.effort_rate_max[i],
                    f"effort_rate_max[{i}]={self.effort_rate_max[i]} must be in "
                    f"(0, {EFFORT_RATE_HARD_CAP}] Nm/s",
                )  # fmt: skip
            if not self.velocity_max[i] > 0.0:
                raise invalid(
                    "SafetyLimits", ("velocity_max", i), self.velocity_max[i],
                    f"velocity_max[{i}]={self.velocity_max[i]} must be > 0 rad/s",
                )  # fmt: skip
            lo, hi = self.position_min[i], self.position_max[i]
            if not lo < hi:
                raise invalid(
                    "SafetyLimits", ("position_min", i), lo,
                    f"position_min[{i}]={lo} must be below position_max[{i}]={hi} rad",
                )  # fmt: skip
        return self

    @property
    def n(self) -> int:
        return len(self.effort_max)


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
