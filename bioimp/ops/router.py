"""Run a Zenoh router (zenoh-python in router mode) until SIGINT/SIGTERM.

Every bioimp service connects to it; across machines, run it on a host every service can
reach and pass --listen tcp/0.0.0.0:7447 (see docs/deploy.md for TLS).
"""

from __future__ import annotations

import argparse
import logging
import threading
from typing import get_args

import zenoh
from pydantic import Field

from bioimp.runtime.bus import listen_endpoints, make_config, open_session
from bioimp.runtime.realtime import prioritise_io
from bioimp.runtime.service import run_service
from bioimp.runtime.settings import LogLevel, ServiceSettings

log = logging.getLogger("bioimp.ops.router")


class RouterSettings(ServiceSettings):
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    connect: list[str] = Field(default_factory=list, description="Other routers to peer with.")
    realtime: bool = Field(
        default=True,
        description="Run the router's threads at SCHED_FIFO (bioimp.runtime.realtime.IO_PRIORITY) "
        "where permitted: every state and command of the loop passes through it.",
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="default tcp/127.0.0.1:7447, or the --zenoh-config file's endpoints",
    )
    parser.add_argument("--connect", action="append", metavar="ENDPOINT", help="peer routers")
    parser.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 router config")
    parser.add_argument("--log-level", choices=get_args(LogLevel))
    parser.add_argument(
        "--no-realtime",
        dest="realtime",
        action="store_const",
        const=False,
        help="keep the router's threads at SCHED_OTHER (default: SCHED_FIFO where permitted)",
    )


def main(settings: RouterSettings, stop: threading.Event) -> int:
    # Zenoh's own log (stdout) only when asked for, e.g. the ACL's refusals: RUST_LOG=info,
    # zenoh::net::routing::interceptor::access_control=debug (bioimp.ops.secure.ROUTER_RUST_LOG).
    zenoh.try_init_log_from_env()
    endpoints = ", ".join(listen_endpoints(make_config(settings, mode="router"), "router"))
    if settings.realtime:
        log.info("scheduler: %s", prioritise_io())
    with open_session(settings, mode="router", wait_s=0.0) as session:
        log.info("zenoh router %s listening on %s", session.zid(), endpoints)
        print(f"router ready on {endpoints}", flush=True)
        stop.wait()
    return 0


def run(args: argparse.Namespace) -> int:
    return run_service(RouterSettings, args, main, "router")
