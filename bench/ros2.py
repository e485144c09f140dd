"""The ROS 2 bridge: what ``bioimp up --backend ros2`` runs (the emulated arm at its default
500 Hz, ``bioimp ros2-gateway``, the unchanged controller on its 1 kHz internal clock, with the
command lines and CPUs of ``bioimp.ops.up.plan``), measured where it matters for the arm.

- **bridge latency**: a state's emulator stamp (ROS time, this host's clock) -> the first
  command answering it handed to DDS by the gateway, from the gateway's ``~/bridge_latency``
  histogram (25 us buckets, whole-window percentiles). It spans DDS to the gateway, the
  Zenoh round trip through the controller and the gateway's checks; the one DDS hop back to
  the arm is not in it (a command carries no stamp to time it by).
- **on time**: the share of the emulator's states answered within one of its periods (so
  that the command is there for the next step), and the share of its steps that applied a
  command received since the step before (the emulator's own count).
- **intake**: the gateway's states taken / the emulator's states published, the gateway's
  ROS stamp -> Zenoh publish (RobotStatus.lateness), and each process's CPU share.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.up import WARMUP_S, Statuses, free_endpoint
from bioimp.ops.process import Child, ChildFailed, Group, ensure_alive, wait_for
from bioimp.ops.up import UpSettings, plan, ros2_python
from bioimp.runtime.timing import histogram_percentile_us
from schemas.status import LATENCY_BUCKET_US

RATE_HZ = 500.0
"""The emulator's default rate (UR's; docs/ros2.md)."""


def _events(child: Child, event: str) -> list[dict[str, Any]]:
    out = []
    for line in child.log_path.read_text(errors="replace").splitlines():
        if line.startswith("{") and f'"{event}"' in line:
            with contextlib.suppress(json.JSONDecodeError):  # a line being written
                out.append(json.loads(line))
    return out


def _histograms(probe: Child) -> list[np.ndarray]:
    out = []
    for line in probe.log_path.read_text(errors="replace").splitlines():
        if line.startswith('{"histogram"'):
            with contextlib.suppress(json.JSONDecodeError):
                out.append(np.asarray(json.loads(line)["histogram"], dtype=np.int64))
    return out


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run(group: Group, seconds: float) -> dict[str, Any]:
    python = ros2_python(None)
    if python is None:
        raise ChildFailed("no Python with rclpy: run ./dev (it makes .venv-ros2); docs/ros2.md")
    endpoint = free_endpoint()
    the_plan = plan(
        UpSettings(backend="ros2", ros2_python=python, router=endpoint, state_dir=Path("/tmp"))
    )
    ros_env = {
        "ROS_DOMAIN_ID": str(os.getpid() % 100 + 101),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "ROS_LOG_DIR": str(Path(tempfile.gettempdir()) / "bioimp-bench-ros"),
    }
    children: dict[str, Child] = {}
    for service in the_plan.services:
        if service.name in ("supervisor", "arm_watchdog"):
            continue  # the loop alone: no dashboard, and no second subscriber to the commands
        argv = list(service.argv)
        if service.name == "arm":
            argv += ["-p", "stats_s:=1.0"]
        env = {**ros_env, **(service.env or {})} if service.name in ("arm", "robot") else None
        children[service.name] = group.command(service.name, argv, cpus=service.cpus, env=env)
        if service.name == "router":
            children["router"].wait_output("router ready", 60)
    probe = group.command(
        "probe", [python, "-m", "bench.ros2_probe", "/bioimp_gateway"], env=ros_env,
        cwd=Path(__file__).resolve().parents[1],
    )  # fmt: skip
    watch = [*children.values(), probe]
    statuses = Statuses(endpoint)
    try:
        wait_for(
            lambda: (s := statuses.latest_robot()) is not None and s.mode == "torque"
            and _histograms(probe) and _events(children["arm"], "stats"),
            180, "the gateway forwarding commands to the emulated arm", watch,
        )  # fmt: skip
        pause = threading.Event()
        pause.wait(WARMUP_S)
        first = _snapshot(children, probe, statuses)
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            ensure_alive(*watch)
            pause.wait(min(left, 0.5))
        last = _snapshot(children, probe, statuses)
        inside = [s for s in statuses.robot.all() if first["status"].stamp_ns < s.stamp_ns]
    finally:
        statuses.close()
    return _figures(first, last, inside)


def _snapshot(children: dict[str, Child], probe: Child, statuses: Statuses) -> dict[str, Any]:
    return {
        "at": time.monotonic(),
        "histogram": _histograms(probe)[-1],
        "stats": _events(children["arm"], "stats")[-1],
        "status": statuses.latest_robot(),
        "cpu_s": {name: _cpu_s(child.pid) for name, child in children.items()},
    }


def _figures(first: dict[str, Any], last: dict[str, Any], inside: list[Any]) -> dict[str, Any]:
    seconds = last["at"] - first["at"]
    histogram = last["histogram"] - first["histogram"]
    steps = last["stats"]["steps"] - first["stats"]["steps"]
    fresh = last["stats"]["fresh"] - first["stats"]["fresh"]
    period_buckets = int(1e6 / RATE_HZ) // LATENCY_BUCKET_US
    within_period = int(histogram[:period_buckets].sum())
    taken = last["status"].steps - first["status"].steps
    return {
        "seconds": round(seconds, 1),
        "emulator_rate_hz": RATE_HZ,
        "emulator_states": steps,
        "emulator_late_steps": last["stats"]["late"] - first["stats"]["late"],
        "gateway_states_taken_pct": round(100.0 * taken / steps, 2) if steps else None,
        "states_answered": int(histogram.sum()),
        "bridge_latency_us": {
            f"p{q:g}": histogram_percentile_us(histogram, q) for q in (50, 99, 99.9)
        },
        "on_time_pct": round(100.0 * within_period / steps, 2) if steps else None,
        "emulator_fresh_command_pct": round(100.0 * fresh / steps, 2) if steps else None,
        "commands_per_s_at_emulator": round(
            (last["stats"]["commands"] - first["stats"]["commands"]) / seconds, 1
        ),
        "gateway_state_out_p99_us_median_second": _median([s.lateness.p99_us for s in inside]),
        "watchdog_trips": last["status"].watchdog_trips - first["status"].watchdog_trips,
        "cpu_pct": {
            name: round(100.0 * (last["cpu_s"][name] - first["cpu_s"][name]) / seconds, 1)
            for name in first["cpu_s"]
        },
    }


def _median(values: list[float]) -> float | None:
    return round(float(np.median(values)), 1) if values else None


def rows(result: dict[str, Any]) -> list[tuple[str, Any, str]]:
    latency = result["bridge_latency_us"]
    return [
        ("emulator states", result["emulator_states"], f"at {RATE_HZ:g} Hz"),
        ("gateway took, %", result["gateway_states_taken_pct"], "of the emulator's states"),
        ("bridge latency p50, us", latency["p50"], "stamp -> answering command to DDS"),
        ("bridge latency p99, us", latency["p99"], ""),
        ("answered within a period, %", result["on_time_pct"], f"{1e6 / RATE_HZ:g} us"),
        ("steps with a fresh command, %", result["emulator_fresh_command_pct"], "at the arm"),
        ("commands/s at the emulator", result["commands_per_s_at_emulator"], ""),
        ("watchdog trips", result["watchdog_trips"], "the gateway's"),
        *((f"CPU %, {name}", value, "") for name, value in result["cpu_pct"].items()),
    ]
