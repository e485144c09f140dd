"""The service entry: settings, logging, signals, then ``main(settings, stop)`` (``run_service``)."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Callable
from typing import TypeVar

from bioimp.runtime.cli import settings_from_args
from bioimp.runtime.settings import ServiceSettings

S = TypeVar("S", bound=ServiceSettings)


def setup_logging(level: str = "info", name: str = "bioimp") -> None:
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format=f"%(asctime)s {name} %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )


def stop_on_signals(stop: threading.Event) -> None:
    """SIGINT/SIGTERM set ``stop``; a second one exits at once."""

    def handler(signum: int, _frame: object) -> None:
        if stop.is_set():
            raise SystemExit(128 + signum)
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def run_service(
    settings_cls: type[S],
    args: argparse.Namespace,
    main: Callable[[S, threading.Event], int],
    name: str,
) -> int:
    """The one entry of every service: settings from flags over BIOIMP_* env (exit 2 with the
    field when invalid), logging, a stop event set by SIGINT/SIGTERM, then ``main(settings,
    stop)``; its return is the exit code."""
    settings = settings_from_args(settings_cls, args)
    setup_logging(settings.log_level, name)
    stop = threading.Event()
    stop_on_signals(stop)
    return main(settings, stop)
