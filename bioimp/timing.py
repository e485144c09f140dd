"""Timing figures for status reports and benchmarks, without allocating on the hot path."""

from __future__ import annotations

import threading

import numpy as np

from schemas.status import Summary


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


def percentiles_us(
    samples_ns: np.ndarray, qs: tuple[float, ...] = (50, 99, 99.9)
) -> dict[str, float]:
    """Benchmark helper: p50/p99/p99.9/max of ns samples, in us."""
    if samples_ns.size == 0:
        return {}
    values = np.percentile(samples_ns, qs)
    out = {f"p{q:g}_us": float(v) / 1e3 for q, v in zip(qs, values, strict=True)}
    out["max_us"] = float(samples_ns.max()) / 1e3
    out["count"] = int(samples_ns.size)
    return out
