"""Lockstep speed: the full stack over Zenoh against the raw back-to-back ping-pong rate.

``bioimp sim --clock lockstep`` publishes state n and steps only once the command for n is
back, so each step costs one round trip plus everything both processes do per tick. Its
steps/s, divided by the back-to-back raw round trips/s measured through the same router in
the same run, says how much of the transport's limit the stack reaches. The real-time factor
(simulated s per wall s) is what an experiment gains from lockstep. Figures come from the
sim's 1 Hz status (steps, sim_time), so the benchmark adds no load on the data path.
"""

from __future__ import annotations

import os
import threading
import time
from typing import Any

from bench.loop import Link, start_stack, window_summaries
from bench.observer import Observer
from bench.report import ratio
from bioimp.ops.process import Group, ensure_alive, wait_for
from bioimp.runtime.bus import open_session
from bioimp.runtime.settings import ServiceSettings
from schemas.keys import DEFAULT_ROBOT
from schemas.status import RobotStatus

TARGET_RATIO = 0.75
SCENARIOS = ("sawing", "disturbance")


def one_scenario(
    group: Group, endpoint: str, scenario: str, duration_s: float, link: Link = "router"
) -> dict[str, Any]:
    pause = threading.Event()
    with open_session(ServiceSettings(connect=[endpoint]), wait_s=10) as session:
        observer = Observer(session, DEFAULT_ROBOT, streams=False)
        preset = scenario if scenario in ("sawing", "disturbance") else "sawing"
        started = time.monotonic()
        controller, sim = start_stack(group, endpoint, "lockstep", scenario, preset, link)
        watch = (controller, sim)

        def stepping() -> list[RobotStatus]:
            return [s for s in observer.statuses()[1] if s.steps > 0]

        # Two status samples with steps already running: the first is the window's start.
        wait_for(lambda: len(stepping()) >= 2, 90, "the lockstep sim to step", watch)
        first = stepping()[-1]
        startup_s = time.monotonic() - started
        pause.wait(duration_s)
        ensure_alive(*watch)
        wait_for(
            lambda: stepping()[-1].stamp_ns > first.stamp_ns + int(duration_s * 1e9) - 500_000_000,
            10,
            "the sim's status at the end of the window",
            watch,
        )
        last = stepping()[-1]
        exit_codes = {c.name: c.stop() for c in (sim, controller)}
        observer.close()
        controller_status = observer.statuses()[0]

    wall_s = (last.stamp_ns - first.stamp_ns) / 1e9
    steps = last.steps - first.steps
    sim_s = (
        None if last.sim_time is None or first.sim_time is None else last.sim_time - first.sim_time
    )
    return {
        "scenario": scenario,
        "link": link,
        "load_average_1m": round(os.getloadavg()[0], 2),
        "startup_s": round(startup_s, 1),
        "seconds": round(wall_s, 3),
        "steps": steps,
        "steps_per_s": round(steps / wall_s, 1) if wall_s > 0 else None,
        "real_time_factor": round(sim_s / wall_s, 3) if sim_s is not None and wall_s > 0 else None,
        "sim_reported_rtf": last.real_time_factor,
        "missed_commands": last.missed_commands - first.missed_commands,
        "controller_compute": window_summaries(
            controller_status, "compute", first.stamp_ns, last.stamp_ns
        ),
        "controller_latency": window_summaries(
            controller_status, "latency", first.stamp_ns, last.stamp_ns
        ),
        "exit_codes": exit_codes,
    }


def run(
    group: Group,
    endpoint: str,
    transport: dict[str, Any],
    costs: dict[str, Any],
    duration_s: float,
    scenarios: tuple[str, ...] = SCENARIOS,
) -> dict[str, Any]:
    raw_rate = transport["back_to_back"]["round_trips_per_s"]
    raw_p50 = transport["back_to_back"]["rtt"].get("p50_us")
    # One raw round trip (its pinger already pays the sim's wake-up) + the stack's own work
    # + the controller's thread hop, if nothing else waited.
    work, hop = (
        costs["lockstep_step_work"].get("p50_us"),
        transport["thread_hop_1khz"].get("p50_us"),
    )
    predicted_period = (
        None if None in (raw_rate, work, hop) else round(1e6 / raw_rate + work + hop, 1)
    )
    raw_direct_rate = transport.get("direct", {}).get("back_to_back", {}).get("round_trips_per_s")
    raw_chain_rate = transport.get("chain", {}).get("back_to_back", {}).get("round_trips_per_s")
    runs = []
    for scenario in scenarios:
        # Through the router (the deployment) and as the experiments run it (direct link,
        # sim and controller on one CPU), each against the raw ping-pong placed the same way.
        links: tuple[tuple[Link, Any], ...] = (("router", raw_rate), ("chain", raw_chain_rate))
        for link, raw in links:
            result = one_scenario(group, endpoint, scenario, duration_s, link)
            result["ratio_to_raw"] = ratio(result["steps_per_s"], raw)
            if result["steps_per_s"]:
                result["step_period_us"] = round(1e6 / result["steps_per_s"], 1)
            runs.append(result)
    return {
        "raw_round_trips_per_s": raw_rate,
        "raw_direct_round_trips_per_s": raw_direct_rate,
        "raw_chain_round_trips_per_s": raw_chain_rate,
        "raw_rtt_p50_us": raw_p50,
        "raw_period_us": None if not raw_rate else round(1e6 / raw_rate, 1),
        "predicted_step_period_us": predicted_period,
        "predicted_ratio": None
        if not raw_rate or not predicted_period
        else round(1e6 / raw_rate / predicted_period, 3),
        "target_ratio": TARGET_RATIO,
        "runs": runs,
    }


def rows(result: dict[str, Any]) -> list[tuple[str, Any, str]]:
    out: list[tuple[str, Any, str]] = [
        ("raw round trips/s", result["raw_round_trips_per_s"], "back-to-back, same router"),
        ("raw direct round trips/s", result.get("raw_direct_round_trips_per_s"), "peers"),
        ("raw chain round trips/s", result.get("raw_chain_round_trips_per_s"), "one CPU"),
        ("predicted ratio", result["predicted_ratio"], "raw period / (raw + work + 1 hop)"),
    ]
    for r in result["runs"]:
        name = f"{r['scenario']} ({r.get('link', 'router')})"
        out += [
            (f"{name} steps/s", r["steps_per_s"], f"{r['steps']} steps over {r['seconds']} s"),
            (f"{name} ratio to raw", r["ratio_to_raw"], f"target >= {TARGET_RATIO}x"),
            (f"{name} step period us", r.get("step_period_us"), ""),
            (f"{name} real-time factor", r["real_time_factor"], "simulated s per wall s"),
            (f"{name} missed commands", r["missed_commands"], "lockstep timeouts"),
        ]
    return out
