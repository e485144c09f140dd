"""Timing figures for status reports and benchmarks, without allocating on the hot path."""

from __future__ import annotations

import threading

import numpy as np

from schemas.status import LATENCY_BUCKET_US, LATENCY_BUCKETS, Summary


class Window:
    """A ring of the last ``size`` samples (ns); ``summary()`` gives count/p50/p99/max in us."""

    def __init__(self, size: int = 4096) -> None:
        self._buf = np.zeros(size, dtype=np.int64)
        self._n = 0
        self._i = 0
        self._lock = threading.Lock()

    def add(self, value_ns: int) -> None:
        with self._lock:
            self._buf[self._i] = value_ns
            self._i = (self._i + 1) % self._buf.size
            if self._n < self._buf.size:
                self._n += 1

    def summary(self, reset: bool = True) -> Summary:
        with self._lock:
            data = self._buf[: self._n].copy()
            if reset:
                self._n = 0
                self._i = 0
        if data.size == 0:
            return Summary()
        p50, p99 = np.percentile(data, [50, 99])
        return Summary(
            count=int(data.size),
            p50_us=max(float(p50) / 1e3, 0.0),
            p99_us=max(float(p99) / 1e3, 0.0),
            max_us=max(float(data.max()) / 1e3, 0.0),
        )


_BUCKET_NS = LATENCY_BUCKET_US * 1000


def histogram_percentile_us(counts: np.ndarray, q: float) -> float | None:
    """The upper edge of the bucket holding the q-th percentile (conservative by < 1 bucket);
    inf if it falls in the open-ended last bucket, None without samples."""
    total = int(counts.sum())
    if total == 0:
        return None
    rank = q / 100.0 * total
    index = int(np.searchsorted(np.cumsum(counts), rank, side="left"))
    return float("inf") if index >= LATENCY_BUCKETS else float((index + 1) * LATENCY_BUCKET_US)


class AnswerLatency:
    """The robot side's view of the loop: its state published -> the command answering it
    received, on its own clock (so it includes both transport legs and the controller).

    ``published`` is called by the loop for every state, ``answered`` by the command handler
    for every accepted command; only the first command answering a state counts. A ring of
    ``size`` stamps: a command answering a state older than that is not timed (it is stale).
    """

    def __init__(self, size: int = 256) -> None:
        self._seq = np.full(size, -1, dtype=np.int64)
        self._stamp_ns = np.zeros(size, dtype=np.int64)
        self._size = size
        self.window = Window()
        self.histogram = np.zeros(LATENCY_BUCKETS + 1, dtype=np.int64)
        """Cumulative counts per LATENCY_BUCKET_US, the last bucket open-ended."""

    def published(self, seq: int, stamp_ns: int) -> None:
        i = seq % self._size
        self._stamp_ns[i] = stamp_ns
        self._seq[i] = seq

    def answered(self, seq: int, now_ns: int) -> None:
        i = seq % self._size
        if self._seq[i] == seq:
            self._seq[i] = -1  # timed once: a second command for the same state is not
            latency_ns = now_ns - int(self._stamp_ns[i])
            self.window.add(latency_ns)
            self.histogram[min(max(latency_ns, 0) // _BUCKET_NS, LATENCY_BUCKETS)] += 1


class AnsweredShare:
    """Per status period: the share of steps that applied a fresh command, from the robot
    side's own cumulative counters (steps, steps without a fresh command)."""

    def __init__(self) -> None:
        self._steps = 0
        self._missed = 0

    def update(self, steps: int, missed: int) -> float | None:
        """Percent answered since the last call; None if no step was taken."""
        d_steps, d_missed = steps - self._steps, missed - self._missed
        self._steps, self._missed = steps, missed
        if d_steps <= 0:
            return None
        return 100.0 * max(d_steps - d_missed, 0) / d_steps
