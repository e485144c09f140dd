"""Process edge helpers: logging and signals. Services call these from their CLI, not main()."""

from __future__ import annotations

import logging
import signal
import sys
import threading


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
