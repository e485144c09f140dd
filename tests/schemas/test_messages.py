"""The contract models: round trips, every invalid case rejected with the field named."""

from __future__ import annotations

import json

import pytest
from pydantic import BaseModel, ValidationError

from schemas import (
    ALL_MODELS,
    Ack,
    AdaptationState,
    ControllerStatus,
    ErrorReply,
    EStop,
    EStopReport,
    Gains,
    JointCommand,
    JointGains,
    JointState,
    LimitsReport,
    Perturbation,
    RecorderStatus,
    RobotStatus,
    SafetyLimits,
    ScenarioState,
    Summary,
    SupervisorStatus,
    decode,
    encode,
    keys,
    model_for_key,
    preset,
)
from schemas.codec import Rejected, encoding_of
from schemas.description import RobotDescription, sha256_of
from schemas.export import DEFAULT_DIR, render
from schemas.messages import Vec3
from schemas.robot import joint_names

SEVEN = [0.1, -0.2, 0.3, 0.4, -0.5, 0.6, 0.7]
NAMES = list(joint_names("left"))
HEAD = {"seq": 3, "stamp_ns": 1_700_000_000_000_000_000}


def description_example(**changes: object) -> RobotDescription:
    urdf = '<robot name="two"><link name="a"/></robot>'
    fields: dict[str, object] = {
        "model": "two",
        "joint_names": ["j0", "j1"],
        "n": 2,
        "position_min": [-1.0, -2.0],
        "position_max": [1.0, 2.0],
        "velocity_max": [2.0, 2.0],
        "effort_max": [40.0, 10.0],
        "default_posture": [0.0, 0.5],
        "gravity_compensated": True,
        "tool_frame": "a",
        "urdf": urdf,
        "urdf_sha256": sha256_of(urdf),
    }
    return RobotDescription.model_validate({**fields, **changes})


def examples() -> dict[str, BaseModel]:
    summary = Summary(count=10, p50_us=5.0, p99_us=9.0, max_us=12.0)
    return {
        "JointState": JointState(
            **HEAD, name=NAMES, position=SEVEN, velocity=SEVEN, effort=SEVEN, sim_time=1.5
        ),
        "JointCommand": JointCommand(**HEAD, state_seq=2, effort=SEVEN),
        "AdaptationState": AdaptationState(
            **HEAD,
            state_seq=2,
            error=SEVEN,
            error_rate=SEVEN,
            sliding_error=SEVEN,
            gamma=SEVEN,
            feedforward=SEVEN,
            stiffness=SEVEN,
            damping=SEVEN,
            torque=SEVEN,
            q_desired=SEVEN,
        ),
        "Gains": preset("sawing"),
        "JointGains": JointGains(
            alpha=[8.0] * 7,
            beta=[1.0] * 7,
            eta=[0.5] * 7,
            k_min=[5.0] * 7,
            k_max=[200.0] * 7,
            q_desired=SEVEN,
        ),
        "SafetyLimits": SafetyLimits(),
        "EStop": EStop(**HEAD, engaged=True, reason="test", source="pytest"),
        "ScenarioState": ScenarioState(
            **HEAD,
            scenario="sawing",
            phase="pull",
            sim_time=2.0,
            force=Vec3(x=1.0),
            point=Vec3(z=0.5),
            link="left_hand",
            saw_position=0.05,
            cycle=1,
        ),
        "Perturbation": Perturbation(
            **HEAD, link="left_lower_forearm", force=Vec3(y=20.0), duration_s=1.0
        ),
        "Ack": Ack(side="controller", revision=4, applied_at_state_seq=120),
        "LimitsReport": LimitsReport(side="robot", limits=SafetyLimits()),
        "EStopReport": EStopReport(side="robot", engaged=False),
        "ErrorReply": ErrorReply(error="validation", detail="k_min[0]: too big"),
        "ControllerStatus": ControllerStatus(
            **HEAD,
            lifecycle="active",
            estop_engaged=False,
            clock="state",
            scheduler="SCHED_OTHER",
            ticks=5,
            commands=5,
            tick_rate_hz=1000.0,
            compute=summary,
            latency=summary,
            jitter=summary,
            deadline_misses=0,
            rejected={"stale": 1},
            gains_revision=1,
            limits_revision=0,
        ),
        "RobotStatus": RobotStatus(
            **HEAD,
            backend="sim",
            clock="lockstep",
            mode="torque",
            gravity_compensation=True,
            steps=10,
            lateness=summary,
            missed_commands=0,
            watchdog_trips=0,
            rejected={},
            limits_revision=0,
            estop_engaged=False,
        ),
        "SupervisorStatus": SupervisorStatus(**HEAD, url="http://127.0.0.1:8000", requests=3),
        "RecorderStatus": RecorderStatus(
            **HEAD, path="/tmp/x.mcap", messages=10, dropped=0, channels=3, bytes_written=100
        ),
        "RobotDescription": description_example(),
    }


def test_every_model_has_an_example() -> None:
    assert set(examples()) == set(ALL_MODELS)


@pytest.mark.parametrize("name", sorted(ALL_MODELS))
def test_round_trip(name: str) -> None:
    message = examples()[name]
    decoded = decode(type(message), encode(message), encoding_of(type(message)))
    assert decoded == message


def rejected(model: type[BaseModel], payload: dict | str | bytes) -> Rejected:
    raw = (
        payload
        if isinstance(payload, bytes)
        else (payload if isinstance(payload, str) else json.dumps(payload)).encode()
    )
    result = decode(model, raw)
    assert isinstance(result, Rejected), f"accepted: {result}"
    return result


def state_payload(**changes: object) -> dict:
    base = json.loads(examples()["JointState"].model_dump_json())
    base.update(changes)
    return base


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"position": SEVEN[:6]}, "position"),
        ({"velocity": SEVEN + [0.0]}, "velocity"),
        ({"effort": "seven"}, "effort"),
        ({"extra": 1}, "extra"),
        ({"seq": -1}, "seq"),
        ({"name": [NAMES[0]] * 7}, "name"),
    ],
)
def test_invalid_joint_state_names_the_field(changes: dict, field: str) -> None:
    result = rejected(JointState, state_payload(**changes))
    assert result.reason == "validation"
    assert field in result.detail


def test_nan_and_inf_are_rejected_even_as_json_literals() -> None:
    text = json.dumps(state_payload()).replace('"position": [0.1', '"position": [NaN')
    assert "NaN" in text
    assert "position" in rejected(JointState, text).detail
    text = json.dumps(state_payload()).replace('"effort": [0.1', '"effort": [Infinity')
    assert "effort" in rejected(JointState, text).detail
    with pytest.raises(ValidationError, match="torque"):
        AdaptationState.model_validate(
            {
                **json.loads(examples()["AdaptationState"].model_dump_json()),
                "torque": [float("nan")] * 7,
            }
        )


def test_malformed_and_oversized_payloads() -> None:
    assert rejected(JointState, b"{not json").reason == "malformed"
    assert rejected(JointState, b"\xff\xfe\x00").reason == "malformed"
    assert rejected(JointState, b"[" * 70_000).reason == "too_large"
    assert decode(JointState, encode(examples()["JointState"]), encoding_of(EStop)) == Rejected(
        "wrong_schema", f"expected {encoding_of(JointState)}, got {encoding_of(EStop)}"
    )


def gains_payload(**changes: object) -> dict:
    base = json.loads(preset("disturbance").model_dump_json())
    base.update(changes)
    return base


@pytest.mark.parametrize(
    ("changes", "needle"),
    [
        ({"k_min": [300.0] * 7}, "k_min[0]"),
        ({"k_max": [600.0] * 7, "k_min": [5.0] * 7}, "hard cap"),
        ({"beta": [-1.0] * 7}, "beta"),
        ({"alpha": [1.0] * 6}, "alpha"),
        ({"pi": 0.0}, "pi"),
        ({"a": -0.1}, "a"),
        ({"eta": [float("inf")] * 7}, "eta"),
        ({"q_desired": [0.0] * 6}, "q_desired: 6 values"),
        ({"k_max": [200.0] * 8}, "the gains are for 8 joints"),
        ({"surprise": True}, "surprise"),
    ],
)
def test_invalid_gains_are_rejected_naming_the_field(changes: dict, needle: str) -> None:
    assert needle in rejected(Gains, gains_payload(**changes)).detail


def test_gains_accept_one_value_for_every_joint() -> None:
    gains = Gains.model_validate(gains_payload(alpha=8, eta=[0.5], k_min=5, k_max=200))
    assert gains.alpha == [8.0] and gains.n == 7, "q_desired's 7 values say n"
    sized = gains.for_joints(7)
    assert sized.alpha == [8.0] * 7 and sized.eta == [0.5] * 7 and sized.k_max == [200.0] * 7
    assert sized.beta == gains.beta and sized.qd_desired == [0.0] * 7
    with pytest.raises(ValidationError, match="beta: 7 values for 6 joints"):
        gains.for_joints(6)
    one_value = {name: 1.0 for name in ("alpha", "beta", "eta", "k_min", "k_max")}
    latching = Gains.model_validate(gains_payload(**one_value, q_desired=None, qd_desired=[0.0]))
    assert latching.n == 1 and latching.for_joints(6).alpha == [1.0] * 6, "fits any n"


def test_presets_carry_the_papers_values() -> None:
    d, s = preset("disturbance"), preset("sawing")
    assert (d.pi, d.delta, d.a, d.b) == (1.3, 0.01, 0.1, 10.0)
    assert d.beta == [1.0, 1.0, 0.4, 3.5, 0.3, 0.3, 0.5] and d.alpha == [8.0] * 7
    assert d.k_min == [5.0] * 7 and d.k_max == [200.0] * 7
    assert (s.pi, s.delta, s.a, s.b) == (1.3, 0.008, 0.6, 12.0)
    assert s.beta == [5.0, 2.0, 0.6, 0.2, 0.2, 0.24, 0.75] and s.alpha == [5.0] * 7
    assert s.k_min == [5.0] * 7 and s.k_max == [100.0] * 7
    assert d.q_desired == [0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0] and d.qd_desired == [0.0] * 7
    with pytest.raises(ValueError, match="unknown preset"):
        preset("juggling")


@pytest.mark.parametrize(
    ("changes", "needle"),
    [
        ({"effort_max": [0.0] * 7}, "effort_max[0]"),
        ({"effort_rate_max": [1001.0] * 7}, "effort_rate_max[0]"),
        ({"velocity_max": [2.0, 0.0] + [1.0] * 5}, "velocity_max[1]"),
        ({"position_min": [0.5] * 7, "position_max": [0.4] * 7}, "position_min[0]"),
        ({"effort_max": [10.0] * 6}, "effort_rate_max: 7 values but effort_max has 6"),
        ({"command_timeout_s": 0.0}, "command_timeout_s"),
        ({"state_timeout_s": 5.0}, "state_timeout_s"),
    ],
)
def test_invalid_limits_are_rejected_naming_the_field(changes: dict, needle: str) -> None:
    payload = {**json.loads(SafetyLimits().model_dump_json()), **changes}
    assert needle in rejected(SafetyLimits, payload).detail


LIMITS = json.loads(SafetyLimits().model_dump_json())


@pytest.mark.parametrize(
    ("model", "payload", "field"),
    [
        (Gains, gains_payload(k_min=[300.0] * 7), "k_min.0"),
        (Gains, gains_payload(k_max=[600.0] * 7, k_min=[5.0] * 7), "k_max.0"),
        (Gains, gains_payload(eta=[1.0] * 6), "eta"),
        (SafetyLimits, {**LIMITS, "effort_max": [0.0] * 7}, "effort_max.0"),
        (
            SafetyLimits,
            {**LIMITS, "position_min": [0.5] * 7, "position_max": [0.4] * 7},
            "position_min.0",
        ),
        (JointState, state_payload(name=[NAMES[0]] * 7), "name"),
    ],
)
def test_rules_across_fields_are_located_at_their_field(
    model: type[BaseModel], payload: dict, field: str
) -> None:
    """A refusal's violations name the field of a rule across fields, so no receiver has to
    find it in the message."""
    result = rejected(model, payload)
    assert [(v.field, v.type) for v in result.violations] == [(field, "value_error")]


def test_perturbation_is_bounded() -> None:
    with pytest.raises(ValidationError, match="200 N"):
        Perturbation(**HEAD, link="left_hand", force=Vec3(x=500.0), duration_s=1.0)
    with pytest.raises(ValidationError, match="duration_s"):
        Perturbation(**HEAD, link="left_hand", force=Vec3(x=5.0), duration_s=100.0)


def test_keys() -> None:
    assert keys.joint_state("baxter-left") == "bioimp/baxter-left/joint_state"
    assert keys.perturb("r1") == "bioimp/r1/scenario/perturb"
    assert keys.health("r1", "robot") == "bioimp/r1/health/robot"
    assert keys.description("r1") == "bioimp/r1/description"
    assert keys.parse_health("bioimp/r1/health/controller") == ("r1", "controller")
    for bad in ("a/b", "*", "", "a b", "x$y"):
        with pytest.raises(ValueError, match="one key chunk"):
            keys.joint_state(bad)
    assert model_for_key("bioimp/r1/joint_command") is JointCommand
    assert model_for_key("bioimp/r1/scenario/perturb") is Perturbation
    assert model_for_key("elsewhere/r1/joint_command") is None


def test_exported_json_schemas_are_up_to_date() -> None:
    expected = render()
    on_disk = {p.name: p.read_text() for p in DEFAULT_DIR.glob("*.json")}
    stale = sorted(
        name for name in expected.keys() | on_disk.keys() if expected.get(name) != on_disk.get(name)
    )
    assert not stale, f"schemas/json is stale for {stale}: run `bioimp schemas export`"
