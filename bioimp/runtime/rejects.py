"""Counting rejected input by reason (no Zenoh here: the pure control path counts too)."""

from __future__ import annotations

import logging
import threading
import time

log = logging.getLogger("bioimp.rejects")


class RejectCounter:
    """Counts rejected inputs by reason; logs the first of each burst, not every one."""

    def __init__(self, name: str, quiet_s: float = 1.0) -> None:
        self.name = name
        self.counts: dict[str, int] = {}
        self._quiet_ns = int(quiet_s * 1e9)
        self._last_ns = 0
        self._lock = threading.Lock()

    def reject(self, reason: str, detail: str = "") -> None:
        now = time.monotonic_ns()
        with self._lock:
            self.counts[reason] = self.counts.get(reason, 0) + 1
            new_burst = now - self._last_ns > self._quiet_ns
            self._last_ns = now
        if new_burst:
            log.warning("%s: rejected input (%s): %s", self.name, reason, detail[:300])

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counts)

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self.counts.values())
