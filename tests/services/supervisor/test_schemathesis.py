"""Property-based conformance of the live API to its own OpenAPI document (schemathesis):
every status code documented (so no undocumented 5xx), bodies, content types and headers as
documented. Positive and negative cases, a few examples per operation to stay fast.

The operations are driven through Hypothesis directly: schemathesis's lazy pytest fixture
does not work with pytest 9, and the schema only exists once the stack is up."""

from __future__ import annotations

import traceback

import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from tests.services.supervisor.conftest import API, ROBOT, Stack

CHECKS = [
    # Each operation documents its status codes; a 503 is documented where the bus may not
    # answer, a 500 nowhere: status code conformance is "no undocumented 5xx".
    status_code_conformance,
    content_type_conformance,
    response_headers_conformance,
    response_schema_conformance,
]
EXAMPLES_PER_MODE = 3
NOTHING_TO_NEGATE = {f"GET {API}/healthz"}
"""Operations without any parameter, header or body (the health check takes no token): the
negative mode has nothing to make invalid, and Hypothesis says so (Unsatisfiable). Only there
is that accepted; anywhere else, and in positive mode always, it is a failure."""


def inputs(operation: schemathesis.APIOperation) -> list[str]:
    kinds = ("path_parameters", "query", "headers", "cookies")
    return [p.name for kind in kinds for p in getattr(operation, kind)] + [
        b.media_type for b in operation.body
    ]


def exercise(strategy: object, positive: bool, base_url: str, headers: dict[str, str]) -> None:
    @given(case=strategy)
    @settings(
        max_examples=EXAMPLES_PER_MODE,
        deadline=None,
        database=None,
        derandomize=True,
        phases=[Phase.explicit, Phase.generate],
        suppress_health_check=list(HealthCheck),
    )
    def call(case: schemathesis.Case) -> None:
        # Aim at the real robot: a random id only ever exercises the 404 path.
        if positive and (case.path_parameters or {}).get("robot") not in (None, ROBOT):
            case.path_parameters["robot"] = ROBOT
        case.call_and_validate(base_url=base_url, headers=headers, checks=CHECKS)

    call()


def test_responses_match_the_openapi_document(stack: Stack) -> None:
    schema = schemathesis.openapi.from_url(stack.url + API + "/openapi.json")
    headers = {"Authorization": f"Bearer {stack.token}"}
    failures: list[str] = []
    operations = [result.ok() for result in schema.get_all_operations()]
    assert len(operations) >= 14, [op.label for op in operations]

    labels = {op.label for op in operations}
    assert labels >= NOTHING_TO_NEGATE, labels
    for operation in operations:
        if operation.label in NOTHING_TO_NEGATE:
            assert inputs(operation) == [], f"{operation.label} takes {inputs(operation)} now"
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
            strategy = operation.as_strategy(generation_mode=mode)
            try:
                exercise(strategy, mode.is_positive, stack.url, headers)
            except Unsatisfiable:
                if mode.is_positive or operation.label not in NOTHING_TO_NEGATE:
                    failures.append(f"{operation.label} [{mode.value}]: no case could be made")
            except Exception as exc:  # collect every operation's failure, then report all
                detail = "".join(traceback.format_exception(exc))[-4000:]
                failures.append(f"{operation.label} [{mode.value}]: {detail}")

    assert not failures, "\n\n".join(failures)
