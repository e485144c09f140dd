"""`bioimp health`: the healthcheck compose.yaml runs, against a real router."""

from __future__ import annotations

import subprocess
import sys

import zenoh

from bioimp.runtime.bus import declare_token
from schemas import keys


def health(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "bioimp.cli", "health", *args],
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_healthy_only_while_the_named_services_hold_their_tokens(
    router: str, session: zenoh.Session
) -> None:
    missing = health("controller", "--connect", router)
    assert missing.returncode == 1
    assert "not alive: controller" in missing.stderr

    token = declare_token(session, keys.health("baxter-left", "controller"))
    try:
        alive = health("controller", "--connect", router)
        assert alive.returncode == 0, alive.stderr
        assert "alive: controller" in alive.stdout
        assert health("controller", "robot", "--connect", router).returncode == 1
    finally:
        token.undeclare()


def test_an_unreachable_router_or_a_dead_url_is_unhealthy(router: str) -> None:
    assert health("--connect", "tcp/127.0.0.1:1", "--timeout-s", "0.5").returncode == 1
    dead_url = health("--connect", router, "--http", "http://127.0.0.1:1/healthz")
    assert dead_url.returncode == 1
    assert "does not answer 2xx" in dead_url.stderr
