"""REST API and live dashboard for a running bioimp robot: gains, safety limits, e-stop,
telemetry, audit log. Writes need a bearer token; see docs/operations.md."""

from __future__ import annotations

import argparse

from bioimp.runtime.cli import add_service_arguments


def add_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("supervisor (env: BIOIMP_HOST, BIOIMP_PORT, ...)")
    group.add_argument("--host", help="address to bind (default 127.0.0.1: loopback only)")
    group.add_argument("--port", type=int, help="TCP port (default 8000)")
    group.add_argument(
        "--state-dir",
        metavar="DIR",
        help="SQLite database and generated token (default $XDG_STATE_HOME/bioimp/supervisor, "
        "else ~/.local/state/bioimp/supervisor)",
    )
    group.add_argument(
        "--token-file",
        metavar="F",
        help="tokens, one name:token (role operator) or name:role:token per line, roles "
        "viewer, operator, admin; re-read when it changes (default: BIOIMP_TOKENS, else an "
        "operator token generated into the state dir on first start)",
    )
    group.add_argument(
        "--require-read-token",
        action="store_true",
        default=None,
        help="require a token for reads from loopback too (remote reads always need one)",
    )
    group.add_argument(
        "--estop-on-tank-depleted",
        action="store_true",
        default=None,
        help="engage the e-stop when a controller's energy tank reaches its floor (gains with "
        "a tank only; a depletion is always audited)",
    )
    add_service_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from bioimp.runtime.service import run_service
    from services.supervisor.service import main
    from services.supervisor.settings import SupervisorSettings

    return run_service(SupervisorSettings, args, main, "supervisor")
