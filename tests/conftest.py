"""Fixtures shared by every test: a real Zenoh router subprocess and client sessions on loopback."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import pytest
import zenoh

from bioimp.runtime.bus import open_session
from bioimp.runtime.settings import ServiceSettings
from tests.support import Proc, on_free_port

pytest_plugins = ["pytester", "tests.require_all"]


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Callable[..., Proc]]:
    """Start ``bioimp`` subprocesses; all are stopped at teardown (logs shown on failure)."""
    started: list[Proc] = []

    def start(
        *args: str,
        name: str | None = None,
        env: dict[str, str] | None = None,
        python: str | None = None,
        module: str = "bioimp.cli",
        prefix: Sequence[str] = (),
    ) -> Proc:
        proc = Proc(
            list(args), tmp_path, name or f"{args[0]}-{len(started)}", env, python, module, prefix
        )
        started.append(proc)
        return proc

    yield start
    for proc in reversed(started):
        proc.stop()


@pytest.fixture
def router(procs: Callable[..., Proc]) -> str:
    """A real ``bioimp router`` on a free loopback port; returns its endpoint."""

    def start(port: int) -> str:
        endpoint = f"tcp/127.0.0.1:{port}"
        procs("router", "--listen", endpoint, name="router").wait_output("router ready", 60)
        return endpoint

    return on_free_port(start)


def client_settings(endpoint: str) -> ServiceSettings:
    return ServiceSettings(connect=[endpoint])


@pytest.fixture
def session(router: str) -> Iterator[zenoh.Session]:
    with open_session(client_settings(router), wait_s=5) as s:
        yield s


@pytest.fixture
def session_factory(router: str) -> Iterator[Callable[[], zenoh.Session]]:
    opened: list[zenoh.Session] = []

    def open_one() -> zenoh.Session:
        s = open_session(client_settings(router), wait_s=5)
        opened.append(s)
        return s

    yield open_one
    for s in opened:
        s.close()
