"""RobotDescription: lengths agree with n, limits are ordered, the hash is the URDF's; every
refusal is structured (field and pydantic error type), never text to parse."""

from __future__ import annotations

import json

import pytest

from schemas import decode, encode
from schemas.codec import Rejected
from schemas.description import RobotDescription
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
