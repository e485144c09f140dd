"""Bad payloads for every key a service subscribes to or answers, drawn by hypothesis.

Hypothesis draws a *plan* per payload (which kind of damage, which field, which values, which
bytes); ``realise`` turns a plan into bytes. Kinds: random bytes, truncated JSON, wrong JSON
types, wrong vector lengths, NaN/Inf (JSON tokens), huge numbers, extra fields, missing
fields, non-objects, and messages that are well formed but must still be refused by the
receiver's own rules (stale stamps, commands answering no published state, gains at an old
revision, values beyond the hard caps, unknown links). Drawing cheap plans in lists keeps
10 000 payloads per key within a few seconds; every payload kept is checked to be refused
(schema-invalid, or in one of the refused-by-rule kinds), so none is a message a service
should act on.
"""

from __future__ import annotations

import json
import math
import random
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from hypothesis import HealthCheck, Phase, given, seed, settings
from hypothesis import strategies as st

from bioimp.arm.models import model
from schemas.codec import Rejected, decode
from schemas.description import RobotDescription, sha256_of
from schemas.messages import (
    EStop,
    Gains,
    JointCommand,
    JointState,
    Perturbation,
    SafetyLimits,
    Vec3,
)
from schemas.presets import preset
from schemas.robot import joint_names

Doc = dict[str, Any]
JOINTS = list(joint_names("left"))
FAR_FUTURE_SEQ = 2**62
"""A JointCommand for this state answers no state the robot side published: refused."""
NON_FINITE = [math.nan, math.inf, -math.inf]
HUGE: list[Any] = [1e308, -1e308, 1.7976931348623157e308, 10**400, -(10**400), 2**64, -(2**63) - 1]
WRONG_TYPES: list[Any] = [None, True, False, "x", "nan", [], {}, [[1.0]], {"x": 1}, "", "∞"]
OPTIONAL = {
    "sim_time",
    "mode",
    "q_desired",
    "qd_desired",
    "revision",
    "expected_revision",
    "reason",
    "source",
    "torque",
    "effort_max",
    "position_min",
    "position_max",
    "velocity_max",
    "command_timeout_s",
    "state_timeout_s",
}
"""Fields with a default: leaving one out is no error."""


def base_state() -> Doc:
    return JointState(
        seq=1,
        stamp_ns=time.time_ns(),
        name=JOINTS,
        position=[0.0] * 7,
        velocity=[0.0] * 7,
        effort=[0.0] * 7,
    ).model_dump(mode="json")


def base_command() -> Doc:
    return JointCommand(
        seq=1, stamp_ns=time.time_ns(), state_seq=FAR_FUTURE_SEQ, effort=[0.0] * 7
    ).model_dump(mode="json")


def base_gains() -> Doc:
    return preset("sawing").model_dump(mode="json")


def base_limits() -> Doc:
    return SafetyLimits().model_dump(mode="json")


def base_description() -> Doc:
    """A small valid description: generic damage on a 16 kB URDF would make 160 MB corpora."""
    urdf = '<robot name="fuzz"><link name="base"/></robot>'
    doc = model("baxter-left").description().model_dump(mode="json")
    return doc | {"urdf": urdf, "urdf_sha256": sha256_of(urdf)}


def base_estop() -> Doc:
    return EStop(seq=1, stamp_ns=time.time_ns(), engaged=True).model_dump(mode="json")


def base_perturb() -> Doc:
    return Perturbation(
        seq=1,
        stamp_ns=time.time_ns(),
        link="left_lower_forearm",
        force=Vec3(x=10.0),
        duration_s=0.1,
    ).model_dump(mode="json")


def dumps(doc: Any) -> bytes:
    # allow_nan: NaN/Infinity tokens are what a careless sender emits; the receiver must cope.
    return json.dumps(doc, allow_nan=True).encode()


@dataclass(frozen=True, slots=True)
class Plan:
    kind: int
    a: int
    b: int
    x: float

    @property
    def raw(self) -> bytes:
        """Random bytes, 0-95 of them, determined by the draw."""
        return random.Random(self.a ^ (self.b << 31)).randbytes(self.b % 96)


def _plan(bits: int, x: float) -> Plan:
    # One wide integer split in three: each primitive hypothesis draws costs the same, so two
    # draws per plan instead of four halve the generation time.
    return Plan(bits & 0x3FF, (bits >> 10) & 0x7FFFFFFF, bits >> 41, x)


PLANS = st.builds(_plan, st.integers(0, 2**62), st.floats(allow_nan=True, allow_infinity=True))

GENERIC_KINDS = (
    "wrong_type",
    "wrong_length",
    "non_finite",
    "huge",
    "extra_field",
    "missing_field",
    "truncated",
    "not_an_object",
    "random_bytes",
)


class Key:
    """A key's base message, its bad-by-rule kinds, and the model its receivers decode."""

    def __init__(
        self,
        name: str,
        model: type,
        base: Callable[[], Doc],
        refused_by_rule: dict[str, Callable[[Doc, Plan], None]],
    ) -> None:
        self.name = name
        self.model = model
        self.base = base
        self.refused_by_rule = refused_by_rule
        doc = base()
        self.fields = sorted(doc)
        self.vectors = sorted(k for k, v in doc.items() if isinstance(v, list) and k != "name")
        self.scalars = sorted(
            k for k, v in doc.items() if isinstance(v, int | float) and not isinstance(v, bool)
        )
        self.required = [f for f in self.fields if f not in OPTIONAL]
        unusable = {"wrong_length": not self.vectors, "missing_field": not self.required}
        kinds = [k for k in GENERIC_KINDS if not unusable.get(k)]
        self.kinds = kinds + sorted(refused_by_rule)

    def realise(self, plan: Plan) -> tuple[str, bytes]:
        # Mixed with ``a``: hypothesis favours small integers, which would favour kind 0.
        kind = self.kinds[(plan.kind * 2654435761 + plan.a) % len(self.kinds)]
        d = self.base()
        a, b, x = plan.a, plan.b, plan.x
        # Vary the untouched fields too, so that most plans give distinct payloads.
        counter = "seq" if "seq" in d else "revision"
        d[counter] = (a * 7919 + b) % 10**9
        if kind in self.refused_by_rule:
            self.refused_by_rule[kind](d, plan)
        elif kind == "wrong_type":
            d[self.fields[a % len(self.fields)]] = WRONG_TYPES[b % len(WRONG_TYPES)]
        elif kind == "wrong_length":
            n = b % 41
            d[self.vectors[a % len(self.vectors)]] = [x if math.isfinite(x) else 0.0] * (
                n if n != 7 else 8
            )
        elif kind == "non_finite":
            value = NON_FINITE[b % 3]
            name = (self.vectors + self.scalars)[a % (len(self.vectors) + len(self.scalars))]
            if isinstance(d[name], list):
                d[name] = [value if i == b % 7 else v for i, v in enumerate(d[name])]
            else:
                d[name] = value
        elif kind == "huge":
            value = HUGE[b % len(HUGE)]
            name = (self.vectors + self.scalars)[a % (len(self.vectors) + len(self.scalars))]
            d[name] = [value] * len(d[name]) if isinstance(d[name], list) else value
        elif kind == "extra_field":
            d[f"extra_{a % 1000}"] = x if b % 2 else WRONG_TYPES[b % len(WRONG_TYPES)]
        elif kind == "missing_field":
            drop = [f for i, f in enumerate(self.required) if (a >> i) & 1] or [
                self.required[b % len(self.required)]
            ]
            for name in drop:
                d.pop(name, None)
        elif kind == "truncated":
            encoded = dumps(d)
            return kind, encoded[: a % len(encoded)]
        elif kind == "not_an_object":
            return kind, dumps([x, WRONG_TYPES[b % len(WRONG_TYPES)]][: 1 + a % 2])
        else:
            return kind, plan.raw
        return kind, dumps(d)


# --- kinds that are well formed but refused by the receiver's rules -------------------------


def _stale(d: Doc, p: Plan) -> None:
    d["seq"] = p.a
    d["stamp_ns"] = time.time_ns() - 2 * 10**9 - p.b * 10**6
    d["position"] = [HUGE[p.a % 3]] * 7 if p.b % 2 else [0.3] * 7


def _unanswerable(d: Doc, p: Plan) -> None:
    d["state_seq"] = FAR_FUTURE_SEQ + p.a
    d["effort"] = [[1e300, -1e300, 1e6, 50.0, -15.0][p.b % 5]] * 7


def _old_revision(d: Doc, p: Plan) -> None:
    d["expected_revision"] = 10**6 + p.a
    d["a"] = (p.b % 500) / 100.0


def _gains_out_of_range(d: Doc, p: Plan) -> None:
    choice = p.b % 5
    if choice == 0:
        d["k_max"] = [500.001 + p.a] * 7
    elif choice == 1:
        d["k_min"] = [100.001 + p.a % 399] * 7  # above the preset's k_max
    elif choice == 2:
        d["pi"] = -float(p.a)
    elif choice == 3:
        d["alpha"] = [-1e-9 - p.a] * 7
    else:
        d["q_desired"] = [3.1 + p.a] * 7


def _limits_out_of_range(d: Doc, p: Plan) -> None:
    choice = p.b % 4
    if choice == 0:
        d["effort_max"] = [50.001 + p.a] * 7
    elif choice == 1:
        d["velocity_max"] = [-float(p.a % 100)] * 7
    elif choice == 2:
        d["position_min"], d["position_max"] = d["position_max"], d["position_min"]
    else:
        d["command_timeout_s"] = 1.001 + p.a if p.a % 2 else 0.0019 - p.a


def _perturb_out_of_range(d: Doc, p: Plan) -> None:
    choice = p.b % 3
    if choice == 0:
        d["force"] = {"x": 200.001 + p.a, "y": 0.0, "z": 0.0}
    elif choice == 1:
        d["torque"] = {"x": 0.0, "y": 0.0, "z": 50.001 + p.a}
    else:
        d["duration_s"] = 10.001 + p.a if p.a % 2 else -float(p.a % 100)


def _as_is(d: Doc, p: Plan) -> None:
    d["model"] = f"fuzz-{p.a % 100_000}"  # distinct payloads, each still valid


def _unknown_link(d: Doc, p: Plan) -> None:
    d["link"] = f"no_such_link_{p.a}"


KEYS: dict[str, Key] = {
    "state": Key("state", JointState, base_state, {"stale": _stale}),
    "command": Key("command", JointCommand, base_command, {"unknown_state_seq": _unanswerable}),
    "gains": Key(
        "gains",
        Gains,
        base_gains,
        {"revision_conflict": _old_revision, "gains_out_of_range": _gains_out_of_range},
    ),
    "limits": Key("limits", SafetyLimits, base_limits, {"beyond_caps": _limits_out_of_range}),
    "estop": Key("estop", EStop, base_estop, {}),
    # A valid description is refused too: the robot side's description is get only.
    "description": Key("description", RobotDescription, base_description, {"read_only": _as_is}),
    "perturb": Key(
        "perturb",
        Perturbation,
        base_perturb,
        {"out_of_range": _perturb_out_of_range, "unknown_link": _unknown_link},
    ),
}
SCHEMA_VALID_BY_RULE = {
    "stale",
    "unknown_state_seq",
    "revision_conflict",
    "unknown_link",
    "read_only",
}
"""Kinds whose payloads decode fine and are refused by the receiver's own check."""


@dataclass
class Corpus:
    key: str
    payloads: list[bytes]
    kinds: dict[str, int]
    schema_invalid: int
    """Payloads the contract's decoder refuses (the rest are refused by a receiver's rule)."""


def generate(key: str, count: int = 10_000, batch: int = 50) -> Corpus:
    """``count`` distinct refused payloads for ``key``, drawn by hypothesis (seeded runs)."""
    spec = KEYS[key]
    found: dict[bytes, str] = {}
    schema_invalid = 0

    def take(plans: list[Plan]) -> None:
        nonlocal schema_invalid
        for plan in plans:
            if len(found) >= count:
                return
            kind, payload = spec.realise(plan)
            if payload in found:
                continue
            decoded = decode(spec.model, payload)
            if isinstance(decoded, Rejected):
                schema_invalid += 1
            elif kind not in SCHEMA_VALID_BY_RULE:
                continue  # damage that happened to leave a valid message: not a bad payload
            found[payload] = kind

    for run in range(50):
        if len(found) >= count:
            break
        examples = math.ceil((count - len(found)) / batch * 1.3) + 1
        collect = seed(run)(
            settings(
                max_examples=examples,
                database=None,
                deadline=None,
                phases=[Phase.generate],
                suppress_health_check=list(HealthCheck),
            )(given(st.lists(PLANS, min_size=batch, max_size=batch))(take))
        )
        collect()
    assert len(found) >= count, f"{key}: only {len(found)} distinct payloads"
    kinds: dict[str, int] = {}
    for kind in found.values():
        kinds[kind] = kinds.get(kind, 0) + 1
    return Corpus(key, list(found), kinds, schema_invalid)
