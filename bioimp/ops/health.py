"""Check that services are alive: their liveliness tokens are declared through the router.

    bioimp health controller robot --connect tcp/router:7447

Exits 0 when every named service of the robot holds its token ``bioimp/{robot}/health/{name}``
(and, with --http, when the URL answers 2xx), else 1, printing what is missing; 2 for a
service name it does not know. Container healthchecks (compose.yaml) and operators use it;
without names it lists who is alive.
"""

from __future__ import annotations

import argparse
import sys
import urllib.error
import urllib.request
from collections.abc import Mapping
from typing import ClassVar

from pydantic import Field

from bioimp.runtime.cli import add_old_spelling, add_service_arguments, settings_from_args
from bioimp.runtime.settings import ServiceSettings
from schemas.keys import SERVICES


class HealthSettings(ServiceSettings):
    http: str | None = Field(default=None, description="Also require this URL to answer 2xx.")
    renamed: ClassVar[Mapping[str, str]] = {"timeout": "timeout_s"}

    timeout_s: float = Field(default=2.0, gt=0.0, description="Seconds to wait for answers.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "services",
        nargs="*",
        metavar="SERVICE",
        help=f"services that must be alive: {', '.join(SERVICES)} (none: list who is alive)",
    )
    parser.add_argument(
        "--http", metavar="URL", help="also require this URL to answer 2xx (e.g. /api/v1/healthz)"
    )
    parser.add_argument(
        "--timeout-s", type=float, metavar="S", help="seconds to wait for answers (default 2)"
    )
    add_old_spelling(parser, "--timeout", "--timeout-s", "S")
    add_service_arguments(parser)


def http_ok(url: str, timeout: float) -> bool:
    try:
        with urllib.request.urlopen(url, timeout=timeout) as response:  # noqa: S310 (operator URL)
            return 200 <= int(response.status) < 300
    except (urllib.error.URLError, OSError, ValueError):
        return False


def run(args: argparse.Namespace) -> int:
    from bioimp.runtime.bus import alive, open_session
    from schemas.keys import PREFIX, parse_health

    unknown = [name for name in args.services if name not in SERVICES]
    if unknown:
        print(f"bioimp health: unknown service(s) {unknown}; known: {SERVICES}", file=sys.stderr)
        return 2
    settings = settings_from_args(HealthSettings, args)
    try:
        with open_session(settings, wait_s=settings.timeout_s) as session:
            keys = alive(session, f"{PREFIX}/{settings.robot}/health/*", timeout=settings.timeout_s)
    except ConnectionError as exc:
        print(f"unhealthy: {exc}", file=sys.stderr)
        return 1
    present = {parsed[1] for key in keys if (parsed := parse_health(key))}
    missing = [name for name in args.services if name not in present]
    print(f"{settings.robot}: alive: {', '.join(sorted(present)) or 'none'}")
    if missing:
        print(f"unhealthy: not alive: {', '.join(missing)}", file=sys.stderr)
        return 1
    if settings.http and not http_ok(settings.http, settings.timeout_s):
        print(f"unhealthy: {settings.http} does not answer 2xx", file=sys.stderr)
        return 1
    return 0
