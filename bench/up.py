"""The deployed loop: exactly what ``bioimp up`` starts, a dashboard client on it, and in the
same run the same loop alone and the raw round trip of the same placement.

Three phases, one after the other, on the same machine within minutes:

1. **raw**: ``bench.transport_peer`` ping and pong placed as ``up`` places the real-time pair
   (both on the pair's CPU, Zenoh peers on a direct link), 1 kHz paced: the transport's floor.
2. **loop alone**: the router, the robot side and the controller with the very command lines
   and CPUs of ``bioimp.ops.up.plan`` (no supervisor, no recorder, no client).
3. **deployed**: ``bioimp up`` itself (its own launcher, every service it starts, ``--record``
   if asked) with a WebSocket client reading the dashboard's telemetry stream at 50 Hz.

Every loop figure is the robot side's own (``RobotStatus``): the share of its 1 kHz steps
that applied a fresh command and, on its own clock, state published -> the command answering
it received (the cumulative 25 us histogram, so whole-window percentiles). The benchmark's
process only listens to 1 Hz statuses and the 50 Hz stream, and keeps to the CPUs that are
not the pair's.
"""

from __future__ import annotations

import os
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.report import ratio
from bench.transport import measure
from bioimp.ops.process import (
    Child,
    ChildFailed,
    ChildSetup,
    Group,
    ensure_alive,
    free_port,
    pair_placement,
    wait_for,
)
from bioimp.ops.up import Plan, UpSettings, plan, ros_python
from bioimp.runtime.bus import Node
from bioimp.runtime.rejects import RejectCounter
from bioimp.runtime.settings import ServiceSettings
from bioimp.runtime.timing import histogram_percentile_us
from schemas import keys
from schemas.keys import DEFAULT_ROBOT
from schemas.status import LATE_TICK_US, ControllerStatus, RobotStatus

TARGET_ANSWERED_PCT = 99.9
TARGET_P50_US = 250.0
TARGET_P99_US = 600.0
TARGET_CONSUMER_EFFECT = 1.10
"""The supervisor, dashboard and recorder may move the loop's figures by at most 10 %."""
WARMUP_S = 3.0
"""After the first commands: imports, first allocations and the first gains set pass."""


def free_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


class Statuses:
    """The robot side's and the controller's 1 Hz statuses, through a node of our own."""

    def __init__(self, endpoint: str) -> None:
        self._node = Node.open(ServiceSettings(connect=[endpoint]), wait_s=60)
        rejects = RejectCounter("bench up")
        self.robot = self._node.status_log(
            keys.status(DEFAULT_ROBOT, "robot"), RobotStatus, rejects
        )
        self.controller = self._node.status_log(
            keys.status(DEFAULT_ROBOT, "controller"), ControllerStatus, rejects
        )

    def latest_robot(self) -> RobotStatus | None:
        return self.robot.latest

    def close(self) -> None:
        self._node.close()


class StreamClient:
    """The dashboard's WebSocket: reads every telemetry frame the supervisor sends."""

    def __init__(self, port: int) -> None:
        self.frames = 0
        self.error: str | None = None
        self._url = f"ws://127.0.0.1:{port}/api/v1/robots/{DEFAULT_ROBOT}/telemetry/stream"
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bench-ws", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        from websockets.sync.client import connect

        # The supervisor's health token appears before uvicorn listens: retry for a while.
        deadline = time.monotonic() + 30.0
        while True:
            try:
                ws = connect(self._url, open_timeout=30)
                break
            except OSError as exc:
                if time.monotonic() > deadline or self._stop.wait(0.2):
                    self.error = f"{type(exc).__name__}: {exc}"[:300]
                    return
        try:
            with ws:
                while not self._stop.is_set():
                    try:
                        ws.recv(timeout=0.5)
                    except TimeoutError:
                        continue
                    self.frames += 1
        except Exception as exc:  # reported, the benchmark goes on without frames
            self.error = f"{type(exc).__name__}: {exc}"[:300]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)


def _window(statuses: Statuses, seconds: float, watch: list[Child]) -> dict[str, Any]:
    """Wait until the loop runs, warm up, then take the robot side's figures over ``seconds``."""
    wait_for(
        lambda: (s := statuses.latest_robot()) is not None and s.steps > 0 and bool(s.answered_pct),
        120,
        "the robot side applying commands",
        watch,
    )
    pause = threading.Event()
    pause.wait(WARMUP_S)
    first = statuses.latest_robot()
    assert first is not None
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        ensure_alive(*watch)
        pause.wait(min(left, 0.5))
    stamp = time.time_ns()
    wait_for(
        lambda: (s := statuses.latest_robot()) is not None and s.stamp_ns > stamp,
        10,
        "the robot side's status after the window",
        watch,
    )
    last = statuses.latest_robot()
    assert last is not None
    inside = [s for s in statuses.robot.all() if first.stamp_ns < s.stamp_ns <= last.stamp_ns]
    controller = [
        s for s in statuses.controller.all() if first.stamp_ns < s.stamp_ns <= last.stamp_ns
    ]
    return figures(first, last, inside, controller)


def figures(
    first: RobotStatus,
    last: RobotStatus,
    inside: list[RobotStatus],
    controller: list[ControllerStatus],
) -> dict[str, Any]:
    steps = last.steps - first.steps
    missed = last.missed_commands - first.missed_commands
    histogram = np.asarray(last.command_latency_histogram, dtype=np.int64)
    if first.command_latency_histogram:
        histogram = histogram - np.asarray(first.command_latency_histogram, dtype=np.int64)
    per_second = [s.answered_pct for s in inside if s.answered_pct is not None]
    return {
        "seconds": round((last.stamp_ns - first.stamp_ns) / 1e9, 1),
        "steps": steps,
        "steps_without_command": missed,
        "answered_pct": round(100.0 * (steps - missed) / steps, 3) if steps else None,
        "answered_pct_worst_second": round(min(per_second), 2) if per_second else None,
        "watchdog_trips": last.watchdog_trips - first.watchdog_trips,
        "latency_us": {
            "count": int(histogram.sum()),
            **{f"p{q:g}": histogram_percentile_us(histogram, q) for q in (50, 99, 99.9)},
            "p99_worst_second": max((s.command_latency.p99_us for s in inside), default=None),
        },
        "sim_lateness_p99_us_median_second": _median([s.lateness.p99_us for s in inside]),
        "controller_compute_p99_us_median_second": _median([s.compute.p99_us for s in controller]),
        "controller_scheduler": controller[-1].scheduler if controller else None,
        **internal_clock(controller),
    }


def internal_clock(controller: list[ControllerStatus]) -> dict[str, Any]:
    """The controller's own deadline timer (with the gateway): ticks within LATE_TICK_US."""
    if len(controller) < 2 or controller[-1].clock != "internal":
        return {}
    first, last = controller[0], controller[-1]
    ticks = last.ticks - first.ticks
    late = last.late_ticks - first.late_ticks
    return {
        "controller_ticks": ticks,
        "controller_late_ticks": late,
        "controller_on_time_pct": round(100.0 * (ticks - late) / ticks, 3) if ticks else None,
        "controller_deadline_misses": last.deadline_misses - first.deadline_misses,
        "controller_jitter_p99_us_median_second": _median([s.jitter.p99_us for s in controller]),
    }


def _median(values: list[float]) -> float | None:
    return round(float(np.median(values)), 1) if values else None


def start_robot(group: Group, python: str, log_dir: Path, cpus: frozenset[int] | None) -> None:
    """The robot a gateway drives: a real rosmaster and the Baxter emulator (on the CPUs that
    are not the pair's: on hardware they are another machine). Their environment becomes ours,
    so the gateways started later find them."""
    import xmlrpc.client

    port = free_port()
    os.environ.update(
        ROS_MASTER_URI=f"http://127.0.0.1:{port}",
        ROS_IP="127.0.0.1",
        ROS_HOSTNAME="127.0.0.1",
        ROS_LOG_DIR=str(log_dir / "ros"),
    )
    master = group.command(
        "rosmaster", [python, "/usr/bin/rosmaster", "--core", "-p", str(port)], ChildSetup(cpus)
    )

    def answers() -> bool:
        try:
            reply: Any = xmlrpc.client.ServerProxy(os.environ["ROS_MASTER_URI"]).getPid("/b")
            return bool(reply[0] == 1)
        except OSError:
            return False

    wait_for(answers, 60, "rosmaster", [master])
    emulator = group.command(
        "emulator", [python, "-m", "services.baxter_gateway.emulator"], ChildSetup(cpus)
    )
    emulator.wait_output('"event": "ready"', 90)


def _stack_settings(
    state_dir: Path, record: Path | None, ros_python: str | None
) -> tuple[UpSettings, list[str]]:
    router = free_endpoint()
    port = free_port()
    argv = ["--router", router, "--port", str(port), "--state-dir", str(state_dir)]
    if record is not None:
        argv += ["--record", str(record)]
    if ros_python is not None:
        argv += ["--backend", "gateway", "--ros-python", ros_python]
    settings = UpSettings(
        router=router,
        port=port,
        state_dir=state_dir,
        record=record,
        log_level="warning",
        backend="sim" if ros_python is None else "gateway",
        ros_python=ros_python,
    )
    return settings, [*argv, "--log-level", "warning"]


def loop_alone(group: Group, seconds: float, stack: Plan, router: str) -> dict[str, Any]:
    """The router, robot side and controller of ``bioimp up``'s plan, nothing else."""
    services = {s.name: s for s in stack.services}
    started: list[Child] = []
    for name in ("router", "controller", "robot"):
        service = services[name]
        child = group.command(f"alone-{name}", service.argv, setup=ChildSetup(service.cpus))
        started.append(child)
        if name == "router":
            child.wait_output("router ready", 60)
    statuses = Statuses(router)
    try:
        return _window(statuses, seconds, started)
    finally:
        statuses.close()
        for child in reversed(started):
            child.stop()


def deployed(
    group: Group,
    seconds: float,
    state_dir: Path,
    record: bool,
    cpus: frozenset[int],
    ros_python: str | None,
) -> dict[str, Any]:
    """``bioimp up`` on ``cpus`` (all the machine's: it places its services itself)."""
    out = state_dir / "run.mcap" if record else None
    settings, argv = _stack_settings(state_dir, out, ros_python)
    up = group.bioimp("up", "up", *argv, setup=ChildSetup(cpus))
    up.wait_output("All services healthy", 180)
    statuses = Statuses(settings.router)
    client = StreamClient(settings.port)
    try:
        frames_before, since = client.frames, time.monotonic()
        result = _window(statuses, seconds, [up])
        elapsed = time.monotonic() - since
        result["stream_frames_per_s"] = round((client.frames - frames_before) / elapsed, 1)
        result["stream_error"] = client.error
    finally:
        client.close()
        statuses.close()
        code = up.stop(15)
    result["up_exit_code"] = code
    if out is not None:
        result["recording_bytes"] = out.stat().st_size if out.exists() else None
    return result


def run(
    group: Group,
    seconds: float,
    baseline_s: float,
    record: bool,
    raw_s: float,
    backend: str = "sim",
) -> dict[str, Any]:
    allowed = frozenset(os.sched_getaffinity(0))
    pair_cpus, other_cpus = pair_placement(allowed)
    ros = None
    with tempfile.TemporaryDirectory(prefix="bioimp-bench-up-") as tmp:
        if backend == "gateway":
            ros = ros_python(None)
            if ros is None:
                raise ChildFailed("--backend gateway needs ROS 1's rospy (see docs/gateway.md)")
            start_robot(group, ros, Path(tmp), other_cpus)
        alone_settings, _argv = _stack_settings(Path(tmp) / "alone", None, ros)
        alone_plan_first = plan(alone_settings)  # placed while this process may use every CPU
        if other_cpus is not None:  # from here on the benchmark keeps off the pair's CPU
            for tid in os.listdir("/proc/self/task"):
                os.sched_setaffinity(int(tid), other_cpus)
        endpoint = free_endpoint()
        router = group.bioimp(
            "raw-router", "router", "--listen", endpoint, setup=ChildSetup(other_cpus)
        )
        router.wait_output("router ready", 60)
        raw = measure(group, endpoint, raw_s, 1.0, mode="peer", setup=ChildSetup(pair_cpus))
        router.stop()
        alone = loop_alone(group, baseline_s, alone_plan_first, alone_settings.router)
        full = deployed(group, seconds, Path(tmp) / "up", record, allowed, ros)
    rtt = raw["paced_1khz"]["rtt"]
    return {
        "load_average_1m": round(os.getloadavg()[0], 2),
        "placement": {
            "pair_cpus": sorted(pair_cpus) if pair_cpus else None,
            "other_cpus": sorted(other_cpus) if other_cpus else None,
        },
        "record": record,
        "backend": backend,
        "raw_rtt_us": {k: rtt.get(f"{k}_us") for k in ("p50", "p99", "p99.9", "max")},
        "loop_alone": alone,
        "deployed": full,
        "ratios": {
            "deployed_p50_over_alone": _finite_ratio(
                full["latency_us"]["p50"], alone["latency_us"]["p50"]
            ),
            "deployed_p99_over_alone": _finite_ratio(
                full["latency_us"]["p99"], alone["latency_us"]["p99"]
            ),
            "deployed_p50_over_raw": _finite_ratio(full["latency_us"]["p50"], rtt.get("p50_us")),
            "deployed_p99_over_raw": _finite_ratio(full["latency_us"]["p99"], rtt.get("p99_us")),
            "deployed_missed_over_alone": _finite_ratio(_missed_share(full), _missed_share(alone)),
        },
        "targets": {
            "answered_pct": TARGET_ANSWERED_PCT,
            "p50_us": TARGET_P50_US,
            "p99_us": TARGET_P99_US,
            "consumer_effect": TARGET_CONSUMER_EFFECT,
            "watchdog_trips": 0,
        },
    }


def _finite_ratio(numerator: float | None, denominator: float | None) -> float | None:
    """A ratio, or None where a side is missing or open-ended (beyond the histogram)."""
    if numerator is None or denominator is None:
        return None
    if not (np.isfinite(numerator) and np.isfinite(denominator)):
        return None
    return ratio(numerator, denominator)


def _missed_share(result: dict[str, Any]) -> float | None:
    steps = result["steps"]
    return result["steps_without_command"] / steps if steps else None


def rows(result: dict[str, Any]) -> list[tuple[str, Any, str]]:
    raw, alone, full, ratios = (
        result["raw_rtt_us"],
        result["loop_alone"],
        result["deployed"],
        result["ratios"],
    )
    record = " + recorder" if result["record"] else ""
    out: list[tuple[str, Any, str]] = [
        ("pair CPUs / others", f"{result['placement']['pair_cpus']} / "
         f"{result['placement']['other_cpus']}", "bioimp.ops.launcher.pair_placement"),
        ("raw RTT p50 / p99 us", f"{raw['p50']} / {raw['p99']}", "same placement, 1 kHz"),
    ]  # fmt: skip
    for label, phase in (("alone", alone), (f"up + dashboard{record}", full)):
        lat = phase["latency_us"]
        out += [
            (f"{label}: answered %", phase["answered_pct"],
             f"target >= {TARGET_ANSWERED_PCT}; {phase['steps_without_command']} of "
             f"{phase['steps']} steps without a fresh command"),
            (f"{label}: worst second %", phase["answered_pct_worst_second"], ""),
            (f"{label}: watchdog trips", phase["watchdog_trips"], "target 0"),
            (f"{label}: latency p50 us", lat["p50"], f"target <= {TARGET_P50_US:g}, robot side"),
            (f"{label}: latency p99 us", lat["p99"], f"target <= {TARGET_P99_US:g}"),
            (f"{label}: latency p99.9 us", lat["p99.9"], ""),
        ]  # fmt: skip
        if "controller_on_time_pct" in phase:
            out.append((f"{label}: controller ticks on time %", phase["controller_on_time_pct"],
                        f"within {LATE_TICK_US} us of the deadline, target >= 99.9"))  # fmt: skip
    out += [
        ("up / alone p50", ratios["deployed_p50_over_alone"], "target <= 1.10"),
        ("up / alone p99", ratios["deployed_p99_over_alone"], "target <= 1.10"),
        ("up / alone missed steps", ratios["deployed_missed_over_alone"], ""),
        ("up / raw p50", ratios["deployed_p50_over_raw"], ""),
        ("stream frames/s", full.get("stream_frames_per_s"), full.get("stream_error") or ""),
    ]
    return out


__all__ = ["rows", "run"]
