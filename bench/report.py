"""What every benchmark shares: machine facts, percentiles, a printed table, the JSON file."""

from __future__ import annotations

import datetime as dt
import json
import os
import platform
import sys
from collections.abc import Iterable, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

TAILS = (50.0, 99.0, 99.9)


def machine() -> dict[str, Any]:
    """Facts that make a figure comparable: when, on what CPU, with which Python and zenoh."""
    return {
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "load_average_1m": round(os.getloadavg()[0], 2),
        "python": platform.python_version(),
        "implementation": platform.python_implementation(),
        "zenoh": metadata.version("eclipse-zenoh"),
        "kernel": platform.release(),
    }


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def tails_us(samples_ns: Sequence[int] | np.ndarray, qs: Iterable[float] = TAILS) -> dict[str, Any]:
    """count, p50/p99/p99.9 and max of nanosecond samples, in microseconds."""
    data = np.asarray(samples_ns, dtype=np.float64)
    if data.size == 0:
        return {"count": 0}
    qs = tuple(qs)
    values = np.percentile(data, qs)
    out: dict[str, Any] = {"count": int(data.size)}
    for q, v in zip(qs, values, strict=True):
        out[f"p{q:g}_us"] = round(float(v) / 1e3, 3)
    out["max_us"] = round(float(data.max()) / 1e3, 3)
    return out


def ratio(numerator: float | None, denominator: float | None) -> float | None:
    if numerator is None or not denominator:
        return None
    return round(numerator / denominator, 3)


def rss_kib(pid: int) -> int | None:
    """Resident set size of a process, KiB (Linux /proc); None if it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return None


def print_table(title: str, rows: Sequence[tuple[str, Any, str]]) -> None:
    """Rows of (figure, value, target or note)."""
    print(f"\n== {title}")
    width = max((len(name) for name, _, _ in rows), default=10)
    for name, value, note in rows:
        shown = _fmt(value)
        print(f"  {name:<{width}}  {shown:>12}  {note}".rstrip())
    sys.stdout.flush()


def _fmt(value: Any) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.3f}" if abs(value) < 1000 else f"{value:.0f}"
    return str(value)


def write_json(path: Path, results: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results, indent=2, sort_keys=False) + "\n")
