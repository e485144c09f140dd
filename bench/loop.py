"""The realtime loop: sim and controller as separate processes, against the raw transport.

``bioimp sim --clock realtime --scenario sawing`` and ``bioimp controller --preset sawing``
run through the same router the transport benchmark just measured. The benchmark process
observes both streams: the state's ``stamp_ns`` (the sim's clock when it built the state) to
the arrival of the command answering it is the same four hops as a raw round trip
(sim -> router -> controller -> router -> back), plus everything the project adds: encoding,
validation, the controller's thread hop, the law, saturation. Sim lateness and controller
compute come from their own 1 Hz status (one p99 per second: the median and the worst
second are reported).
"""

from __future__ import annotations

import os
import threading
import time
from typing import Any, Literal

import numpy as np

from bench.observer import Observer
from bench.report import ratio, rss_kib, tails_us
from bioimp.ops.process import DIRECT_LINK, Child, Group, chain_setup, ensure_alive, wait_for
from bioimp.runtime.bus import open_session
from bioimp.runtime.realtime import prioritise_io
from bioimp.runtime.settings import ServiceSettings
from schemas.keys import DEFAULT_ROBOT
from schemas.status import Summary

TARGET_P50 = 1.3
TARGET_P99 = 1.5
TARGET_ON_TIME = 99.9
PERIOD_NS = 1_000_000

Link = Literal["router", "direct", "chain"]


def start_stack(
    group: Group,
    endpoint: str,
    clock: str,
    scenario: str,
    preset: str,
    link: Link = "router",
) -> tuple[Child, Child]:
    """Controller and sim through the router, as peers on their own link (direct), or as
    ``bioimp experiment`` runs them (chain: direct, both on one CPU at SCHED_BATCH, the
    controller without SCHED_FIFO)."""
    common: tuple[str, ...] = ("--connect", endpoint, "--robot", DEFAULT_ROBOT)
    common += ("--log-level", "warning", *(DIRECT_LINK if link != "router" else ()))
    setup = chain_setup() if link == "chain" else None
    controller = group.bioimp(
        f"controller-{clock}-{scenario}-{link}",
        "controller",
        "--preset",
        preset,
        *common,
        *(("--no-realtime",) if link == "chain" else ()),
        setup=setup,
    )
    sim = group.bioimp(
        f"sim-{clock}-{scenario}-{link}",
        "sim",
        "--clock",
        clock,
        "--scenario",
        scenario,
        *common,
        setup=setup,
    )
    return controller, sim


def window_summaries(statuses: list[Any], field: str, start_ns: int, end_ns: int) -> dict[str, Any]:
    """Per-second Summaries of ``field`` stamped inside the window: median and worst p99."""
    inside: list[Summary] = [
        getattr(s, field) for s in statuses if start_ns <= s.stamp_ns <= end_ns + 1_500_000_000
    ]
    inside = [s for s in inside if s.count]
    if not inside:
        return {"windows": 0}
    p50 = [s.p50_us for s in inside]
    p99 = [s.p99_us for s in inside]
    return {
        "windows": len(inside),
        "p50_us_median": round(float(np.median(p50)), 3),
        "p99_us_median": round(float(np.median(p99)), 3),
        "p99_us_worst": round(max(p99), 3),
        "max_us": round(max(s.max_us for s in inside), 3),
    }


def counter_delta(statuses: list[Any], field: str, start_ns: int, end_ns: int) -> int | None:
    inside = [s for s in statuses if start_ns <= s.stamp_ns <= end_ns + 1_500_000_000]
    before = [s for s in statuses if s.stamp_ns < start_ns]
    if not inside:
        return None
    first = before[-1] if before else inside[0]
    return int(getattr(inside[-1], field) - getattr(first, field))


def run(
    group: Group,
    endpoint: str,
    transport: dict[str, Any],
    costs: dict[str, Any],
    duration_s: float,
) -> dict[str, Any]:
    pause = threading.Event()
    # The observer's Zenoh threads (created with this process's first session) at the
    # services' IO priority, or the observer, not the loop, is late. After the transport's
    # in-process floors: SCHED_FIFO makes this VM's cross-CPU wake-ups several times slower.
    scheduler = prioritise_io()
    with open_session(ServiceSettings(connect=[endpoint]), wait_s=10) as session:
        observer = Observer(session, DEFAULT_ROBOT)
        started = time.monotonic()
        controller, sim = start_stack(group, endpoint, "realtime", "sawing", "sawing")
        watch = (controller, sim)
        wait_for(lambda: observer.commands_seen > 100, 90, "commands from the controller", watch)
        startup_s = time.monotonic() - started
        pause.wait(1.0)  # let start-up transients (imports, first allocations) pass
        rss_start = {c.name: rss_kib(c.pid) for c in watch}
        start_ns = time.time_ns()
        observer.recording = True
        begin = time.monotonic()
        end = begin + duration_s
        # Growth is counted from 10 % into the window (at least 10 s when the window allows):
        # the controller's mlockall makes every thread stack Zenoh spawns at start-up resident,
        # which is start-up, not growth.
        settle_at = begin + min(max(0.1 * duration_s, 10.0), 0.5 * duration_s)
        rss_settled: dict[str, int | None] | None = None
        while (left := end - time.monotonic()) > 0:
            ensure_alive(*watch)
            if rss_settled is None and time.monotonic() >= settle_at:
                rss_settled = {c.name: rss_kib(c.pid) for c in watch}
            pause.wait(min(left, 0.5))
        observer.recording = False
        end_ns = time.time_ns()
        rss_end = {c.name: rss_kib(c.pid) for c in watch}
        settled = rss_settled or rss_start
        # One more status period, so the last second of the window is reported.
        wait_for(
            lambda: any(s.stamp_ns > end_ns for s in observer.statuses()[1]),
            10,
            "the sim's status after the window",
            watch,
        )
        exit_codes = {c.name: c.stop() for c in (sim, controller)}
        observer.close()
        controller_status, robot_status = observer.statuses()
        pairs = observer.pairs()
        state_bytes = np.median(np.asarray(observer.state_bytes)) if observer.state_bytes else None
        command_bytes = (
            np.median(np.asarray(observer.command_bytes)) if observer.command_bytes else None
        )

    answered = pairs["arrival"] >= 0
    latency_ns = (pairs["arrival"] - pairs["stamp"])[answered]
    latency = tails_us(latency_ns)
    # A command is in time if it arrived before the sim published the next state; the sim
    # applies the freshest command at the start of each step, so this slightly flatters.
    consecutive = np.diff(pairs["seq"]) == 1
    next_stamp = pairs["stamp"][1:][consecutive]
    this_arrival = pairs["arrival"][:-1][consecutive]
    on_time = int(np.count_nonzero((this_arrival >= 0) & (this_arrival < next_stamp)))
    checked = int(consecutive.sum())
    rtt = transport["paced_1khz"]["rtt"]
    missed = counter_delta(robot_status, "missed_commands", start_ns, end_ns)
    steps = counter_delta(robot_status, "steps", start_ns, end_ns)
    controller_latency = window_summaries(controller_status, "latency", start_ns, end_ns)
    # Raw RTT + the stack's own work + the controller's one thread hop, if nothing else waited.
    predicted_p50 = _sum(
        rtt.get("p50_us"),
        costs["loop_critical_path"].get("p50_us"),
        transport["thread_hop_1khz"].get("p50_us"),
    )
    return {
        "load_average_1m": round(os.getloadavg()[0], 2),
        "observer_scheduler": scheduler,
        "startup_s": round(startup_s, 1),
        "seconds": round((end_ns - start_ns) / 1e9, 3),
        "states_observed": int(pairs["seq"].size),
        "commands_matched": int(answered.sum()),
        "state_bytes_median": None if state_bytes is None else int(state_bytes),
        "command_bytes_median": None if command_bytes is None else int(command_bytes),
        "latency": latency,
        "raw_rtt": {k: rtt.get(k) for k in ("p50_us", "p99_us", "p99.9_us", "max_us")},
        "ratio_p50": ratio(latency.get("p50_us"), rtt.get("p50_us")),
        "ratio_p99": ratio(latency.get("p99_us"), rtt.get("p99_us")),
        "ratio_p99.9": ratio(latency.get("p99.9_us"), rtt.get("p99.9_us")),
        "predicted_p50_us": predicted_p50,
        "predicted_ratio_p50": ratio(predicted_p50, rtt.get("p50_us")),
        "targets": {
            "ratio_p50": TARGET_P50,
            "ratio_p99": TARGET_P99,
            "on_time_pct": TARGET_ON_TIME,
        },
        "on_time_pct": None
        if missed is None or not steps
        else round(100.0 * (1.0 - missed / steps), 3),
        "observer_on_time_pct": round(100.0 * on_time / checked, 3) if checked else None,
        "sim_steps": steps,
        "sim_missed_commands": missed,
        "sim_missed_pct": round(100.0 * missed / steps, 3)
        if missed is not None and steps
        else None,
        "sim_watchdog_trips": counter_delta(robot_status, "watchdog_trips", start_ns, end_ns),
        "sim_lateness": window_summaries(robot_status, "lateness", start_ns, end_ns),
        "controller_compute": window_summaries(controller_status, "compute", start_ns, end_ns),
        "controller_latency": controller_latency,
        # Medians do not subtract exactly; this splits the p50 roughly into the way out
        # (sim -> router -> controller, through the controller) and the way back.
        "p50_split_us": {
            "sim_to_command_published": controller_latency.get("p50_us_median"),
            "command_published_to_observer": (
                None
                if latency.get("p50_us") is None or controller_latency.get("p50_us_median") is None
                else round(latency["p50_us"] - controller_latency["p50_us_median"], 3)
            ),
            "raw_half_rtt": None if rtt.get("p50_us") is None else round(rtt["p50_us"] / 2, 3),
        },
        "rss_kib": {
            name: {"start": rss_start[name], "settled": settled[name], "end": rss_end[name]}
            for name in rss_start
        },
        "rss_growth_kib": {
            name: (
                None
                if settled[name] is None or rss_end[name] is None
                else rss_end[name] - settled[name]  # type: ignore[operator]
            )
            for name in rss_start
        },
        "rss_growth_from_s": round(settle_at - begin, 1),
        "exit_codes": exit_codes,
    }


def _sum(*parts: float | None) -> float | None:
    return None if any(p is None for p in parts) else round(sum(p for p in parts if p), 3)


def rows(result: dict[str, Any]) -> list[tuple[str, Any, str]]:
    lat, raw = result["latency"], result["raw_rtt"]
    out: list[tuple[str, Any, str]] = []
    for q in ("p50", "p99", "p99.9", "max"):
        note = f"{lat.get('count', 0)} ticks over {result['seconds']} s" if q == "p50" else ""
        out.append((f"state->command {q} us", lat.get(f"{q}_us"), note))
        out.append((f"  raw RTT {q} us", raw.get(f"{q}_us"), "same router, same run"))
    out += [
        ("ratio p50", result["ratio_p50"], f"target <= {TARGET_P50}x"),
        ("ratio p99", result["ratio_p99"], f"target <= {TARGET_P99}x"),
        ("ratio p99.9", result["ratio_p99.9"], ""),
        ("predicted p50 us", result["predicted_p50_us"], "raw RTT + stack work + 1 hop"),
        ("predicted ratio p50", result["predicted_ratio_p50"], "if only the work added"),
        ("command before next step %", result["on_time_pct"], f"sim's count, >= {TARGET_ON_TIME}"),
        ("  observer: before next state %", result["observer_on_time_pct"], "one more hop"),
        ("sim missed commands %", result["sim_missed_pct"], "sim's own count"),
        ("sim lateness p99 us", result["sim_lateness"].get("p99_us_median"), "median second"),
        ("  worst second", result["sim_lateness"].get("p99_us_worst"), ""),
        (
            "controller compute p99 us",
            result["controller_compute"].get("p99_us_median"),
            "median second",
        ),
        ("  worst second", result["controller_compute"].get("p99_us_worst"), ""),
    ]
    for name, rss in result["rss_kib"].items():
        growth = result["rss_growth_kib"][name]
        note = f"start {rss['start']}, end {rss['end']}, growth {growth} KiB"
        out.append(
            (f"RSS {name} KiB", rss["settled"], f"at {result['rss_growth_from_s']} s; {note}")
        )
    return out
