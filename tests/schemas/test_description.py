"""RobotDescription: lengths agree with n, limits are ordered, the hash is the URDF's; every
refusal is structured (field and pydantic error type), never text to parse."""

from __future__ import annotations

import functools
import json

import pytest
from pydantic import ValidationError

from bioimp.arm.models import model
from schemas import decode, encode
from schemas.codec import Rejected, violations_of
from schemas.description import RobotDescription
from schemas.messages import Gains, SafetyLimits
from schemas.presets import preset
from tests.schemas.test_messages import description_example


def refused(**changes: object) -> Rejected:
    payload = json.dumps({**json.loads(encode(description_example()).decode()), **changes})
    result = decode(RobotDescription, payload.encode())
    assert isinstance(result, Rejected), changes
    assert result.reason == "validation"
    return result


def test_a_valid_description_round_trips() -> None:
    example = description_example()
    assert decode(RobotDescription, encode(example)) == example


@pytest.mark.parametrize(
    "changes",
    [
        {"position_min": [-1.0]},
        {"effort_max": [1.0, 1.0, 1.0]},
        {"joint_names": ["j0", "j1", "j2"]},
        {"default_posture": [0.0]},
        {"n": 3},
    ],
)
def test_a_vector_whose_length_is_not_n_is_refused(changes: dict[str, object]) -> None:
    (violation,) = refused(**changes).violations
    assert violation.type == "value_error" and str(list(changes)[0]) in violation.message


@pytest.mark.parametrize(
    ("changes", "needle"),
    [
        ({"position_min": [1.0, -2.0]}, "position_min[0]"),
        ({"default_posture": [0.0, 3.0]}, "default_posture[1]"),
        ({"effort_max": [40.0, 0.0]}, "effort_max[1]"),
        ({"joint_names": ["j0", "j0"]}, "repeat"),
        ({"urdf": "<robot/>"}, "urdf_sha256"),
    ],
)
def test_inconsistent_descriptions_are_refused(changes: dict[str, object], needle: str) -> None:
    (violation,) = refused(**changes).violations
    assert needle in violation.message


def test_extras_nan_and_bad_names_are_refused_naming_the_field() -> None:
    assert refused(extra=1).violations[0].type == "extra_forbidden"
    text = (
        encode(description_example()).decode().replace('"velocity_max":[2.0', '"velocity_max":[NaN')
    )
    nan = decode(RobotDescription, text.encode())
    assert isinstance(nan, Rejected) and nan.violations[0].field == "velocity_max.0"
    assert refused(joint_names=["j 0", "j1"]).violations[0].field == "joint_names.0"
    assert refused(urdf_sha256="0" * 63).violations[0].type == "string_pattern_mismatch"


# --- what a receiver checks against the description ---------------------------------------


@functools.cache
def baxter() -> RobotDescription:
    return model("baxter-left").description(gravity_compensated=True)


def test_the_arms_own_limits_are_the_contracts_defaults_for_baxter() -> None:
    assert baxter().limits() == SafetyLimits()


@pytest.mark.parametrize(
    ("changes", "field", "needle"),
    [
        ({"effort_max": [60.0] + [15.0] * 6}, "effort_max.0", "exceeds left_s0's 50.0 Nm"),
        ({"effort_max": [50.0] * 7}, "effort_max.4", "exceeds left_w0's 15.0 Nm"),
        ({"velocity_max": [2.0] * 7}, "velocity_max.0", "exceeds left_s0's 1.5 rad/s"),
        ({"position_min": [-3.0] + [-1.0] * 6}, "position_min.0", "for joint left_s0"),
        ({"effort_max": [10.0] * 6, "effort_rate_max": [100.0] * 6, "position_min": [-1.0] * 6,
          "position_max": [1.0] * 6, "velocity_max": [1.0] * 6}, "effort_max",
         "6 values per limit for robot baxter-left's 7 joints"),
    ],
)  # fmt: skip
def test_limits_beyond_the_arm_are_refused_at_their_field(
    changes: dict[str, object], field: str, needle: str
) -> None:
    limits = SafetyLimits.model_validate({**SafetyLimits().model_dump(), **changes})
    refusal = baxter().check_limits(limits)
    assert refusal is not None
    (violation,) = violations_of(refusal)
    assert violation.field == field and needle in violation.message
    assert baxter().check_limits(baxter().limits(command_timeout_s=0.1)) is None


def test_gains_are_fitted_to_the_arm_or_refused_at_their_field() -> None:
    gains = preset("disturbance")
    assert baxter().fit_gains(gains) == gains.for_joints(7)
    scalars = Gains.model_validate({**gains.model_dump(), "alpha": 8.0, "k_min": [5.0]})
    fitted = baxter().fit_gains(scalars)
    assert isinstance(fitted, Gains) and fitted.alpha == [8.0] * 7 and fitted.k_min == [5.0] * 7
    outside = gains.model_copy(update={"q_desired": [0.0, -3.0, 0.0, 0.75, 0.0, 1.26, 0.0]})
    refusal = baxter().fit_gains(outside)
    assert isinstance(refusal, ValidationError)
    (violation,) = violations_of(refusal)
    assert violation.field == "q_desired.1" and "left_s1" in violation.message
    six = gains.model_copy(update={"q_desired": None})
    ur5 = baxter().model_copy(update={"n": 6})  # only n matters to fit_gains' length rule
    refusal = ur5.fit_gains(six)
    assert isinstance(refusal, ValidationError)
    assert violations_of(refusal)[0].field == "alpha"
