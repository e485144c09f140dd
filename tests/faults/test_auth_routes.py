"""Every route refuses a missing, wrong or too weak token, and nothing changes.

The routes are enumerated from the live OpenAPI document, so a new one cannot slip through
untested. Each write is called with no token, a wrong one, near misses of the real one
(prefix, suffix, other case, another scheme) and an empty bearer; each must answer 401 or 403
with the ApiError shape, and afterwards the controller's gains, both sides' limits, the
e-stop latches and the audit log are exactly as before. Then every route (reads too: this
module's supervisor runs with --require-read-token) is called with each role's token: the
roles below the route's get 403 naming the role needed, the others get through. The token
file is rotated under the running supervisor.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from schemas.access import ROLES, Role, allows
from schemas.presets import preset
from tests.faults.stack import (
    ADMIN_TOKEN,
    API,
    ROBOT,
    TOKEN,
    TOKEN_LINES,
    VIEWER_TOKEN,
    Observer,
    Stack,
    live_stack,
)

ROLE_TOKENS: dict[Role, str] = {"viewer": VIEWER_TOKEN, "operator": TOKEN, "admin": ADMIN_TOKEN}
HOLDERS = {"viewer": "watcher", "operator": "fault-tests", "admin": "keeper"}
PUBLIC = {("GET", f"{API}/healthz")}
"""Routes that never need a token (probes)."""


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Stack, Observer]]:
    """This module's stack: reads need a token too, so every route's role can be tried."""
    yield from live_stack(tmp_path_factory, "--require-read-token")


def needed_role(method: str, path: str) -> Role:
    """docs/operations.md's table: reads viewer, writes operator, the tokens admin."""
    if path.endswith("/tokens"):
        return "admin"
    return "viewer" if method == "GET" else "operator"


def every_route(openapi: dict[str, Any]) -> list[tuple[str, str]]:
    return sorted(
        (method.upper(), path.replace("{robot}", ROBOT).replace("{name}", "sawing"))
        for path, item in openapi["paths"].items()
        for method in item
    )


WRITE_METHODS = {"post", "put", "patch", "delete"}


def write_routes(openapi: dict[str, Any]) -> list[tuple[str, str]]:
    return sorted(
        (method.upper(), path.replace("{robot}", ROBOT).replace("{name}", "sawing"))
        for path, item in openapi["paths"].items()
        for method in item
        if method in WRITE_METHODS
    )


BAD_CREDENTIALS: dict[str, dict[str, str]] = {
    "no token": {},
    "wrong token": {"Authorization": "Bearer not-the-token-0123456789abcdef"},
    "empty bearer": {"Authorization": "Bearer"},
    "token prefix": {"Authorization": f"Bearer {TOKEN[:-1]}"},
    "token plus a character": {"Authorization": f"Bearer {TOKEN}x"},
    "token upper case": {"Authorization": f"Bearer {TOKEN.upper()}"},
    "basic scheme": {"Authorization": f"Basic {TOKEN}"},
    "token without scheme": {"Authorization": TOKEN},
    "token in a query-like header": {"X-Api-Key": TOKEN},
}


def snapshot(stack: Stack, observer: Observer) -> dict[str, Any]:
    with stack.http() as api:
        audit = api.get("/audit").json()
    return {
        "gains": observer.controller_gains(),
        "limits": observer.limits(),
        "estops": {side: r.engaged for side, r in observer.estops().items()},
        "audit": audit,
    }


def body_for(path: str) -> dict[str, Any] | None:
    if path.endswith("/gains"):
        return preset("sawing").model_dump(mode="json")
    if path.endswith("/limits"):
        return {"effort_max": [10.0] * 7}
    return None


def test_every_write_route_refuses_missing_and_wrong_tokens(
    live: tuple[Stack, Observer],
) -> None:
    stack, observer = live
    origin = stack.url.removesuffix(API)  # the document's paths carry the /api/v1 prefix
    with httpx.Client(base_url=stack.url, timeout=10.0) as anon:
        routes = write_routes(anon.get("/openapi.json").json())
    assert len(routes) >= 6, f"only {routes} write routes in the OpenAPI document"
    before = snapshot(stack, observer)
    refused: dict[str, int] = {}
    with httpx.Client(base_url=origin, timeout=10.0) as client:
        for method, path in routes:
            for label, headers in BAD_CREDENTIALS.items():
                reply = client.request(method, path, json=body_for(path), headers=headers)
                assert reply.status_code in (401, 403), (
                    f"{method} {path} with {label}: {reply.status_code} {reply.text[:300]}"
                )
                body = reply.json()
                assert body["error"] in ("unauthorized", "forbidden") and body["detail"], body
                if reply.status_code == 401:
                    assert reply.headers.get("www-authenticate") == "Bearer", reply.headers
                refused[f"{method} {path}"] = refused.get(f"{method} {path}", 0) + 1
    after = snapshot(stack, observer)
    assert after == before, f"a refused write changed something: {before} -> {after}"
    print(f"\n{len(routes)} write routes x {len(BAD_CREDENTIALS)} bad credentials: all refused")


def test_every_route_admits_exactly_the_roles_it_should(live: tuple[Stack, Observer]) -> None:
    stack, _observer = live
    origin = stack.url.removesuffix(API)
    with httpx.Client(base_url=stack.url, timeout=10.0) as anon:
        routes = [r for r in every_route(anon.get("/openapi.json").json()) if r not in PUBLIC]
    assert ("GET", f"{API}/tokens") in routes and len(routes) >= 15, routes
    outcomes: dict[str, dict[str, int]] = {}
    with httpx.Client(base_url=origin, timeout=30.0) as client:
        for method, path in routes:
            needed = needed_role(method, path)
            for role in ROLES:
                headers = {"Authorization": f"Bearer {ROLE_TOKENS[role]}"}
                reply = client.request(method, path, json=body_for(path), headers=headers)
                outcomes.setdefault(f"{method} {path}", {})[role] = reply.status_code
                if allows(role, needed):
                    assert reply.status_code not in (401, 403), (
                        f"{method} {path} as {role}: {reply.status_code} {reply.text[:300]}"
                    )
                else:
                    assert reply.status_code == 403, (method, path, role, reply.text[:300])
                    body = reply.json()
                    assert body["error"] == "forbidden", body
                    assert f"needs a token of role {needed}" in body["detail"], body
                    assert f"{HOLDERS[role]}'s is {role}" in body["detail"], body
            # Without a token every route is refused too (reads need one here).
            reply = client.request(method, path, json=body_for(path))
            assert reply.status_code == 401, (method, path, reply.status_code)
    print(f"\n{len(routes)} routes x {len(ROLES)} roles: {outcomes}")


def test_the_audit_names_the_token_holder(live: tuple[Stack, Observer]) -> None:
    stack, _observer = live
    with stack.http(ADMIN_TOKEN) as api:
        applied = api.post(f"/robots/{ROBOT}/gains/preset/sawing")
        assert applied.status_code == 200, applied.text
        entry = next(e for e in api.get("/audit").json() if e["id"] == applied.json()["audit_id"])
        assert entry["who"] == "keeper", entry
        holders = {t["name"]: t["role"] for t in api.get("/tokens").json()}
        assert holders == {"fault-tests": "operator", "watcher": "viewer", "keeper": "admin"}


def test_rotating_the_token_file_takes_effect_without_a_restart(
    live: tuple[Stack, Observer],
) -> None:
    stack, _observer = live
    rotated = "fault-tests-rotated-token-0123456789"
    pid = stack.procs["supervisor"].popen.pid

    def replace(text: str) -> None:
        new = stack.token_file.with_suffix(".new")
        new.write_text(text)
        new.chmod(0o600)
        os.replace(new, stack.token_file)  # as `mv` does: the supervisor never reads half a file

    try:
        replace(TOKEN_LINES.replace(TOKEN, rotated))
        with stack.http(TOKEN) as old, stack.http(rotated) as new:
            assert old.post(f"/robots/{ROBOT}/gains/preset/sawing").status_code == 403
            assert new.post(f"/robots/{ROBOT}/gains/preset/sawing").status_code == 200
        # A broken file is not taken: the rotated token stays in force.
        replace("this line is not a token\n")
        with stack.http(rotated) as new:
            assert new.get(f"/robots/{ROBOT}/gains").status_code == 200
    finally:
        replace(TOKEN_LINES)
    with stack.http(TOKEN) as api:
        assert api.get(f"/robots/{ROBOT}/gains").status_code == 200
    assert stack.procs["supervisor"].popen.pid == pid and stack.alive("supervisor")


def test_the_real_token_is_accepted_on_the_same_routes(live: tuple[Stack, Observer]) -> None:
    """The control: the refusals above are the token's, not the route's."""
    stack, _observer = live
    with stack.http() as api:
        reply = api.post(f"/robots/{ROBOT}/gains/preset/sawing")
        assert reply.status_code == 200, reply.text
        reply = api.get(f"/robots/{ROBOT}/gains")
        assert reply.status_code == 200, reply.text
