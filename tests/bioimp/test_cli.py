"""The console script: help everywhere, stubs say so, the router accepts sessions."""

from __future__ import annotations

import subprocess
import sys

import pytest
import zenoh

from bioimp.cli import COMMANDS
from bioimp.runtime.bus import alive, declare_token


def bioimp(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "bioimp.cli", *args], capture_output=True, text=True, timeout=60
    )


def test_top_level_help_lists_every_command() -> None:
    result = bioimp("--help")
    assert result.returncode == 0
    for name in COMMANDS:
        assert name in result.stdout


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_subcommand_has_help(name: str) -> None:
    result = bioimp(name, "--help")
    assert result.returncode == 0, result.stderr
    assert "usage: bioimp " + name in result.stdout


def test_invalid_settings_exit_2_with_a_readable_error() -> None:
    result = bioimp("router", "--listen", "tcp/127.0.0.1:1", "--log-level", "loud")
    assert result.returncode == 2
    assert "--log-level" in result.stderr


def test_router_accepts_sessions(session: zenoh.Session, session_factory) -> None:  # type: ignore[no-untyped-def]
    other = session_factory()
    token = declare_token(other, "bioimp/cli-test/health/recorder")
    try:
        from tests.support import wait_until

        wait_until(
            lambda: alive(session, "bioimp/cli-test/health/*"), 10, "a token through the router"
        )
    finally:
        token.undeclare()
