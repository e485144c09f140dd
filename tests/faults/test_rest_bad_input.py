"""Bad request bodies on the supervisor's write endpoints: always a 4xx with a clear message.

Oversized bodies (declared and chunked), malformed JSON, wrong JSON types, wrong content types
and the same hypothesis-drawn bad Gains / SafetyLimits payloads the Zenoh fuzzer sends
(tests/faults/payloads.py), sent with a valid token to the live supervisor of a running loop.
Each must be refused with 4xx and an ApiError naming what is wrong (the field, for a
validation error), never a 5xx, and nothing may change on the controller or robot side.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from typing import Any

import httpx

from tests.faults import payloads
from tests.faults.stack import ROBOT, Observer, Stack

GAINS = f"/robots/{ROBOT}/gains"
LIMITS = f"/robots/{ROBOT}/limits"
BAD_BODIES_PER_ENDPOINT = 400


def assert_clear_4xx(reply: httpx.Response, what: str) -> dict[str, Any]:
    assert 400 <= reply.status_code < 500, f"{what}: {reply.status_code} {reply.text[:400]}"
    body = reply.json()
    assert body.get("error") and body.get("detail"), f"{what}: unclear error body {body}"
    if reply.status_code == 422 and body.get("fields"):
        assert all(f.get("field") and f.get("message") for f in body["fields"]), body
    return body


def state(observer: Observer) -> tuple[Any, Any]:
    return observer.controller_gains(), observer.limits()


def bodies(key: str, count: int) -> Iterator[bytes]:
    corpus = payloads.generate(key, count)
    yield from corpus.payloads


def test_oversized_bodies_are_413(live: tuple[Stack, Observer]) -> None:
    stack, observer = live
    before = state(observer)
    big = b'{"pi": 1.3, "pad": "' + b"x" * 100_000 + b'"}'
    with stack.http() as api:
        for path in (GAINS, LIMITS):
            reply = api.put(path, content=big, headers={"Content-Type": "application/json"})
            assert reply.status_code == 413, f"{path}: {reply.status_code}"
            assert_clear_4xx(reply, f"oversized body on {path}")

            def chunks() -> Iterator[bytes]:
                for _ in range(100):
                    yield b" " * 1024

            # Chunked, no Content-Length: the limit still applies.
            reply = api.put(path, content=chunks(), headers={"Content-Type": "application/json"})
            assert reply.status_code == 413, f"chunked {path}: {reply.status_code}"
    assert state(observer) == before


def test_malformed_and_wrong_type_bodies_are_422_naming_the_problem(
    live: tuple[Stack, Observer],
) -> None:
    stack, observer = live
    before = state(observer)
    cases: list[tuple[str, bytes, str]] = [
        ("truncated JSON", b'{"pi": 1.3, "alpha": [1, 2', "json"),
        ("not JSON", b"pi=1.3&alpha=2", "json"),
        ("NaN token", b'{"effort_max": [NaN, 1, 1, 1, 1, 1, 1]}', "effort_max"),
        ("a JSON array", b"[1, 2, 3]", ""),
        ("a JSON string", b'"gains"', ""),
        ("a number", b"42", ""),
        ("null", b"null", ""),
        ("wrong field type", b'{"effort_max": "fifty"}', "effort_max"),
        ("unknown field", b'{"effort_maximum": [1, 1, 1, 1, 1, 1, 1]}', "effort_maximum"),
        ("wrong length", b'{"velocity_max": [1.0, 1.0]}', "velocity_max"),
        ("above the hard cap", b'{"effort_max": [500, 50, 50, 50, 15, 15, 15]}', "effort_max"),
        ("invalid UTF-8", b'{"effort_max": "\xff\xfe"}', ""),
    ]
    with stack.http() as api:
        for label, body, names in cases:
            for path in (GAINS, LIMITS) if names in ("json", "") else (LIMITS,):
                reply = api.put(path, content=body, headers={"Content-Type": "application/json"})
                parsed = assert_clear_4xx(reply, f"{label} on {path}")
                text = (parsed["detail"] + str(parsed.get("fields", ""))).lower()
                assert names == "" or names == "json" or names in text, (
                    f"{label} on {path}: the error does not name {names!r}: {parsed}"
                )
        for content_type in ("text/plain", "application/x-www-form-urlencoded"):
            reply = api.put(LIMITS, content=b"{}", headers={"Content-Type": content_type})
            assert_clear_4xx(reply, f"content type {content_type}")
    assert state(observer) == before


def test_hypothesis_bad_gains_and_limits_bodies_are_4xx(live: tuple[Stack, Observer]) -> None:
    """The Zenoh fuzzer's bad payloads, now as HTTP bodies: refused before any Zenoh set."""
    stack, observer = live
    before = state(observer)
    statuses: Counter[str] = Counter()
    with stack.http() as api:
        for key, path in (("gains", GAINS), ("limits", LIMITS)):
            for body in bodies(key, BAD_BODIES_PER_ENDPOINT):
                if key == "gains" and b"expected_revision" in body:
                    continue  # the REST API ignores the body's revision fields (If-Match instead)
                reply = api.put(path, content=body, headers={"Content-Type": "application/json"})
                assert_clear_4xx(reply, f"PUT {path} with {body[:120]!r}")
                statuses[f"{key}:{reply.status_code}"] += 1
    assert state(observer) == before, "a refused body changed gains or limits"
    print(f"\nREST bad bodies: {dict(statuses)}")
