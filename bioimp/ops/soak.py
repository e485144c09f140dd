"""Soak the whole stack: a realtime sawing run with a gain change over HTTP every second and
random perturbations, then print what happened and judge it.

    bioimp soak --duration-s 600

Starts its own Zenoh router on a free loopback port, the realtime sawing simulator, the
controller and the supervisor (each its own process, logs in --log-dir), then for --duration-s
seconds: every --gain-period s it PUTs alternating gains through the supervisor's REST API
(each must be acknowledged with the next revision: an error, a timeout or a skipped revision
is a lost ack); every 0.5-2 s it publishes a random perturbation (10-60 N along +x, +y, +z or -z
on left_lower_forearm, left_upper_forearm or left_lower_elbow, for 0.1-0.5 s); every second
it samples each service's resident memory.

Passes (exit 0) when no service exited, no ack was lost, and each service's RSS over the last
fifth of the run is within --rss-growth-mb of the second fifth (the first is warm-up). Prints
the figures either way (and writes them as JSON with --json FILE).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import statistics
import tempfile
import threading
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from pydantic import Field

from bioimp.ops.health import http_ok
from bioimp.ops.process import Child, Group, on_free_port, router_on_free_port, wait_for
from bioimp.runtime.bus import Node
from bioimp.runtime.cli import add_old_spelling, keep_env_to_self, settings_from_args
from bioimp.runtime.settings import CommandSettings, ServiceSettings
from schemas import keys

PERTURB_LINKS = ("left_lower_forearm", "left_upper_forearm", "left_lower_elbow")
SERVICES = ("router", "sim", "controller", "supervisor")
ROBOT = keys.DEFAULT_ROBOT
STARTUP_TIMEOUT_S = 90.0


class SoakSettings(CommandSettings):
    renamed: ClassVar[Mapping[str, str]] = {
        "duration": "duration_s",
        "gain_period": "gain_period_s",
    }

    duration_s: float = Field(default=600.0, gt=0.0, description="Seconds of realtime sawing.")
    gain_period_s: float = Field(default=1.0, gt=0.0, description="Seconds between gain changes.")
    seed: int = Field(default=0, description="Seed of the perturbations.")
    rss_growth_mb: float = Field(
        default=5.0, ge=0.0, description="Largest accepted RSS growth per service, MB."
    )
    log_dir: Path | None = Field(default=None, description="Service logs (default: a temp dir).")
    json_file: Path | None = Field(default=None, description="Also write the figures here.")
    # (not `json`: that would shadow pydantic's BaseModel.json)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration-s", type=float, metavar="S", help="seconds (default 600)")
    add_old_spelling(parser, "--duration", "--duration-s", "S")
    parser.add_argument(
        "--gain-period-s", type=float, metavar="S", help="seconds between gain changes (default 1)"
    )
    add_old_spelling(parser, "--gain-period", "--gain-period-s", "S")
    parser.add_argument("--seed", type=int, help="seed of the perturbations (default 0)")
    parser.add_argument(
        "--rss-growth-mb",
        type=float,
        help="largest accepted RSS growth per service from the second to the last fifth of "
        "the run, MB (default 5: an idle 600 s run grew the controller by 2.2 MB)",
    )
    parser.add_argument("--log-dir", type=Path, help="service logs (default: a temporary dir)")
    parser.add_argument(
        "--json",
        dest="json_file",
        type=Path,
        metavar="FILE",
        help="also write the figures here (env BIOIMP_JSON_FILE)",
    )


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


@dataclass
class Figures:
    duration_s: float = 0.0
    gain_writes: int = 0
    gain_acks: int = 0
    lost_acks: list[str] = field(default_factory=list)
    ack_latency_ms: dict[str, float] = field(default_factory=dict)
    perturbations: int = 0
    exited: dict[str, int] = field(default_factory=dict)
    rss_mb: dict[str, dict[str, float]] = field(default_factory=dict)
    rss_growth_mb: dict[str, float] = field(default_factory=dict)
    controller: dict[str, Any] = field(default_factory=dict)
    robot: dict[str, Any] = field(default_factory=dict)
    verdict: list[str] = field(default_factory=list)


class Stack:
    """Router, sim, controller, supervisor; each ready by its liveliness token (the router by
    its ready line: it declares none), the supervisor once its HTTP API answers too."""

    def __init__(self, log_dir: Path) -> None:
        self.group = Group(log_dir)
        self.endpoint = ""
        self.http_port = 0
        self.procs: dict[str, Child] = {}
        self.token = "soak-" + os.urandom(16).hex()

    def start(self, name: str, args: list[str]) -> Child:
        proc = self.procs[name] = self.group.bioimp(name, *args)
        return proc

    def start_all(self) -> Node:
        """Start everything; returns a node on the stack's router (the caller closes it)."""

        self.endpoint, _router = router_on_free_port(
            lambda at: self.start("router", ["router", "--listen", at]), STARTUP_TIMEOUT_S
        )
        node = Node.open(ServiceSettings(connect=[self.endpoint]), wait_s=10)
        try:
            connect = ["--connect", self.endpoint]
            sim = self.start(
                "sim", ["sim", "--clock", "realtime", "--scenario", "sawing", *connect]
            )
            sim.wait_alive(node.session, keys.health(ROBOT, "robot"), STARTUP_TIMEOUT_S)
            controller = self.start("controller", ["controller", "--preset", "sawing", *connect])
            controller.wait_alive(node.session, keys.health(ROBOT, "controller"), STARTUP_TIMEOUT_S)
            tokens = self.group.log_dir / "tokens"
            tokens.write_text(f"soak:{self.token}\n")
            tokens.chmod(0o600)
            args = ["supervisor", "--token-file", str(tokens)]
            args += ["--state-dir", str(self.group.log_dir / "supervisor"), *connect]

            def supervisor(port: int) -> None:
                self.http_port = port
                proc = self.start("supervisor", [*args, "--port", str(port)])
                proc.wait_alive(node.session, keys.health(ROBOT, "supervisor"), STARTUP_TIMEOUT_S)
                # Its token comes with the app's start-up, before uvicorn listens.
                url = f"http://127.0.0.1:{port}/api/v1/healthz"
                wait_for(lambda: http_ok(url, 1.0), STARTUP_TIMEOUT_S, "its HTTP API", [proc])

            on_free_port(supervisor)
        except BaseException:
            node.close()
            raise
        return node

    def exited(self) -> dict[str, int]:
        return {n: p.reap() for n, p in self.procs.items() if p.exited()}

    def stop(self) -> None:
        self.group.stop_all(5.0)  # supervisor, controller, sim, router: the reverse of start


def soak(settings: SoakSettings, log_dir: Path) -> Figures:
    import httpx

    from bioimp.runtime import bus
    from schemas.messages import Perturbation, Vec3
    from schemas.presets import preset
    from schemas.status import ControllerStatus, RobotStatus

    figures = Figures()
    stack = Stack(log_dir)
    rng = random.Random(settings.seed)
    robot = ROBOT
    try:
        with stack.start_all() as node:
            rejects = bus.RejectCounter("soak")
            controller_status = node.status_log(
                keys.status(robot, "controller"), ControllerStatus, rejects, keep=1
            )
            robot_status = node.status_log(
                keys.status(robot, "robot"), RobotStatus, rejects, keep=1
            )
            perturb = node.publisher(keys.perturb(robot), Perturbation, bus.TELEMETRY)
            gains = [preset("sawing"), preset("sawing").model_copy(update={"a": 0.5, "b": 10.0})]
            api = httpx.Client(
                base_url=f"http://127.0.0.1:{stack.http_port}/api/v1",
                headers={"Authorization": f"Bearer {stack.token}"},
                timeout=5.0,
            )
            samples: dict[str, list[float]] = {name: [] for name in SERVICES}
            latencies: list[float] = []
            revision: int | None = None
            ticker = threading.Event()
            started = time.monotonic()
            next_gain = next_rss = started
            next_perturb = started + rng.uniform(0.5, 2.0)
            while (now := time.monotonic()) - started < settings.duration_s and not stack.exited():
                if now >= next_gain:
                    next_gain += settings.gain_period_s
                    body = gains[figures.gain_writes % 2].model_dump(mode="json")
                    figures.gain_writes += 1
                    sent = time.perf_counter()
                    try:
                        reply = api.put(f"/robots/{robot}/gains", json=body)
                    except httpx.HTTPError as exc:
                        figures.lost_acks.append(f"write {figures.gain_writes}: {exc!r}")
                    else:
                        latencies.append((time.perf_counter() - sent) * 1e3)
                        got = reply.json().get("revision") if reply.status_code == 200 else None
                        if got is None or (revision is not None and got != revision + 1):
                            figures.lost_acks.append(
                                f"write {figures.gain_writes}: {reply.status_code} "
                                f"revision {got} after {revision}: {reply.text[:200]}"
                            )
                        else:
                            figures.gain_acks += 1
                        revision = got if got is not None else revision
                if now >= next_perturb:
                    next_perturb = now + rng.uniform(0.5, 2.0)
                    force = rng.uniform(10.0, 60.0)
                    direction = rng.choice(((1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, -1)))
                    perturb.put(
                        Perturbation(
                            seq=perturb.next_seq(),
                            stamp_ns=time.time_ns(),
                            link=rng.choice(PERTURB_LINKS),
                            force=Vec3(
                                **dict(zip("xyz", (force * d for d in direction), strict=True))
                            ),
                            duration_s=rng.uniform(0.1, 0.5),
                        )
                    )
                    figures.perturbations += 1
                if now >= next_rss:
                    next_rss += 1.0
                    for name, proc in stack.procs.items():
                        value = rss_mb(proc.pid)
                        if value is not None:
                            samples[name].append(value)
                ticker.wait(max(0.0, min(next_gain, next_perturb, next_rss) - time.monotonic()))
            figures.duration_s = time.monotonic() - started
            figures.exited = stack.exited()
            api.close()
            latest_controller, latest_robot = controller_status.latest, robot_status.latest
    finally:
        stack.stop()
    if latencies:
        ordered = sorted(latencies)
        figures.ack_latency_ms = {
            "p50": round(statistics.median(ordered), 1),
            "p99": round(ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))], 1),
            "max": round(ordered[-1], 1),
        }
    for name, values in samples.items():
        if len(values) >= 5:
            fifth = max(1, len(values) // 5)
            early = statistics.median(values[fifth : 2 * fifth])
            late = statistics.median(values[-fifth:])
            figures.rss_mb[name] = {
                "start": round(values[0], 1),
                "early": round(early, 1),
                "late": round(late, 1),
            }
            figures.rss_growth_mb[name] = round(late - early, 1)
    if (c := latest_controller) is not None:
        figures.controller = {
            "lifecycle": c.lifecycle,
            "ticks": c.ticks,
            "commands": c.commands,
            "tick_rate_hz": round(c.tick_rate_hz, 1),
            "deadline_misses": c.deadline_misses,
            "latency_p99_us": round(c.latency.p99_us),
            "gains_revision": c.gains_revision,
            "rejected": c.rejected,
        }
    if (r := latest_robot) is not None:
        figures.robot = {
            "mode": r.mode,
            "steps": r.steps,
            "real_time_factor": r.real_time_factor and round(r.real_time_factor, 3),
            "missed_commands": r.missed_commands,
            "watchdog_trips": r.watchdog_trips,
            "rejected": r.rejected,
        }
    judge(figures, settings)
    return figures


def judge(figures: Figures, settings: SoakSettings) -> None:
    if figures.exited:
        figures.verdict.append(f"services exited: {figures.exited}")
    if figures.lost_acks:
        figures.verdict.append(f"{len(figures.lost_acks)} lost acks: {figures.lost_acks[:5]}")
    if figures.gain_writes == 0:
        figures.verdict.append("no gain change was made")
    for name, growth in figures.rss_growth_mb.items():
        if growth > settings.rss_growth_mb:
            figures.verdict.append(f"{name} RSS grew {growth} MB > {settings.rss_growth_mb} MB")


def run(parsed: argparse.Namespace) -> int:
    settings = settings_from_args(SoakSettings, parsed)
    keep_env_to_self(SoakSettings)
    if settings.log_dir is not None:
        settings.log_dir.mkdir(parents=True, exist_ok=True)
        figures = soak(settings, settings.log_dir)
    else:
        with tempfile.TemporaryDirectory(prefix="bioimp-soak-") as tmp:
            figures = soak(settings, Path(tmp))
    print(f"soak: {figures.duration_s:.1f} s of realtime sawing")
    print(
        f"  gain changes over HTTP: {figures.gain_writes} sent, {figures.gain_acks} acked, "
        f"{len(figures.lost_acks)} lost; ack latency ms {figures.ack_latency_ms}"
    )
    print(f"  perturbations: {figures.perturbations}")
    print(f"  controller: {figures.controller}")
    print(f"  robot side: {figures.robot}")
    for name, rss in figures.rss_mb.items():
        print(f"  RSS {name}: {rss} MB, growth {figures.rss_growth_mb[name]} MB")
    if settings.json_file is not None:
        settings.json_file.write_text(json.dumps(asdict(figures), indent=2))
    if figures.verdict:
        print("soak FAILED: " + "; ".join(figures.verdict))
        return 1
    print("soak passed: no crash, no lost ack, RSS flat")
    return 0
