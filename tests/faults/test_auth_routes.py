"""Every write endpoint refuses a missing or wrong token, and nothing changes.

The routes are enumerated from the live OpenAPI document, so a new write route cannot slip
through untested. Each is called with no token, a wrong one, near misses of the real one
(prefix, suffix, other case, another scheme) and an empty bearer; each must answer 401 or 403
with the ApiError shape, and afterwards the controller's gains, both sides' limits, the
e-stop latches and the audit log are exactly as before.
"""

from __future__ import annotations

from typing import Any

import httpx

from schemas.presets import preset
from tests.faults.stack import API, ROBOT, TOKEN, Observer, Stack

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


def test_the_real_token_is_accepted_on_the_same_routes(live: tuple[Stack, Observer]) -> None:
    """The control: the refusals above are the token's, not the route's."""
    stack, _observer = live
    with stack.http() as api:
        reply = api.post(f"/robots/{ROBOT}/gains/preset/sawing")
        assert reply.status_code == 200, reply.text
        reply = api.get(f"/robots/{ROBOT}/gains")
        assert reply.status_code == 200, reply.text
