"""The supervisor's one metrics object, on ``prometheus_client``: its own counters (requests,
replies, stream frames) and, collected at each scrape, the fleet's figures (e-stops, liveliness,
the latest controller and robot-side statuses)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import prometheus_client
from prometheus_client import CollectorRegistry, Counter, Gauge, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

from bioimp.runtime.rejects import RejectCounter
from schemas.status import ControllerStatus, RobotStatus
from services.supervisor.fleet import Fleet

# The exposition had no ``*_created`` series before prometheus_client: keep it that way.
prometheus_client.disable_created_metrics()

CONTENT_TYPE = prometheus_client.CONTENT_TYPE_LATEST
Figure = tuple[str, str, Callable[[Any], float]]
"""(kind, help, value of a status)."""
CONTROLLER_FIGURES: dict[str, Figure] = {
    "tick_rate_hz": ("gauge", "Controller ticks per second.", lambda s: s.tick_rate_hz),
    "ticks": ("counter", "Controller ticks since start.", lambda s: s.ticks),
    "commands": ("counter", "Joint commands published.", lambda s: s.commands),
    "deadline_misses": ("counter", "Controller deadline misses.", lambda s: s.deadline_misses),
    "compute_p99_us": ("gauge", "law.step + saturation p99, us.", lambda s: s.compute.p99_us),
    "latency_p99_us": (
        "gauge",
        "State stamp to command publish p99, us.",
        lambda s: s.latency.p99_us,
    ),
    "latency_max_us": (
        "gauge",
        "State stamp to command publish max, us.",
        lambda s: s.latency.max_us,
    ),
    "gains_revision": ("gauge", "Gains revision in force.", lambda s: s.gains_revision),
    "limits_revision": ("gauge", "Limits revision in force.", lambda s: s.limits_revision),
    "active": (
        "gauge",
        "Controller lifecycle is active (1).",
        lambda s: int(s.lifecycle == "active"),
    ),
}
ROBOT_FIGURES: dict[str, Figure] = {
    "steps": ("counter", "Physics steps or states published.", lambda s: s.steps),
    "real_time_factor": ("gauge", "Simulated / wall time.", lambda s: s.real_time_factor or 0.0),
    "missed_commands": (
        "counter",
        "States without a command in time.",
        lambda s: s.missed_commands,
    ),
    "watchdog_trips": ("counter", "Command watchdog trips.", lambda s: s.watchdog_trips),
    "limits_revision": ("gauge", "Limits revision in force.", lambda s: s.limits_revision),
}


def _family(
    kind: str, name: str, help_text: str, labels: list[str]
) -> CounterMetricFamily | GaugeMetricFamily:
    if kind == "counter":
        return CounterMetricFamily(name, help_text, labels=labels)
    return GaugeMetricFamily(name, help_text, labels=labels)


class FleetCollector(Collector):
    """What the fleet knows, read at scrape time (statuses arrive at 1 Hz; nothing to count)."""

    def __init__(self, fleet: Fleet, rejects: RejectCounter) -> None:
        self.fleet = fleet
        self.rejects = rejects

    def collect(self) -> Iterator[Metric]:
        links = sorted(self.fleet.links.items())
        estops = CounterMetricFamily(
            "bioimp_supervisor_estops_total", "E-stop engagements seen, by robot.", labels=["robot"]
        )
        samples = CounterMetricFamily(
            "bioimp_supervisor_samples_received_total",
            "Telemetry samples that reached the supervisor (the <= 50 Hz telemetry/* keys).",
            labels=["robot", "stream"],
        )
        engaged = GaugeMetricFamily(
            "bioimp_estop_engaged", "The supervisor's e-stop latch (1 engaged).", labels=["robot"]
        )
        for robot, link in links:
            estops.add_metric([robot], link.estops)
            samples.add_metric([robot, "joint_state"], link.joint_state.received)
            samples.add_metric([robot, "adaptation"], link.adaptation.received)
            engaged.add_metric([robot], int(link.latch().engaged))
        yield from (estops, samples, engaged)
        alive = GaugeMetricFamily(
            "bioimp_service_alive",
            "Liveliness token present (1) per robot and service.",
            labels=["robot", "service"],
        )
        for robot in self.fleet.robots():
            for service, up in self.fleet.services(robot).items():
                alive.add_metric([robot, service], int(up))
        yield alive
        rejected = CounterMetricFamily(
            "bioimp_supervisor_rejected_total", "Rejected bus inputs by reason.", labels=["reason"]
        )
        for reason, count in sorted(self.rejects.snapshot().items()):
            rejected.add_metric([reason], count)
        yield rejected
        controllers: list[tuple[str, ControllerStatus]] = [
            (r, s) for r, link in links if (s := link.controller_status) is not None
        ]
        robots: list[tuple[str, RobotStatus]] = [
            (r, rs) for r, link in links if (rs := link.robot_status) is not None
        ]
        for prefix, figures, statuses in (
            ("bioimp_controller", CONTROLLER_FIGURES, controllers),
            ("bioimp_robot", ROBOT_FIGURES, robots),
        ):
            for name, (kind, help_text, get) in figures.items():
                suffix = "_total" if kind == "counter" else ""
                family = _family(kind, f"{prefix}_{name}{suffix}", help_text, ["robot"])
                for robot, status in statuses:
                    family.add_metric([robot], get(status))
                yield family


class Metrics:
    """The registry the ``/metrics`` route exposes; one per app (the guard counts into it)."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=False)
        self.requests = Counter(
            "bioimp_supervisor_requests_total",
            "HTTP requests by route and status.",
            ["method", "route", "status"],
            registry=self.registry,
        )
        self.replies = Counter(
            "bioimp_supervisor_replies_total",
            "Replies to the supervisor's set queries by kind, side and result (ack or error code).",
            ["kind", "side", "result"],
            registry=self.registry,
        )
        self.stream_clients = Gauge(
            "bioimp_supervisor_stream_clients", "Open telemetry WebSockets.", registry=self.registry
        )
        self.frames_sent = Counter(
            "bioimp_supervisor_stream_frames_total",
            "Telemetry frames sent.",
            registry=self.registry,
        )

    def request(self, method: str, route: str, status: int) -> None:
        self.requests.labels(method, route, str(status)).inc()

    def reply(self, what: str, side: str, result: str) -> None:
        self.replies.labels(what, side, result).inc()

    def requests_served(self) -> int:
        return int(sum(s.value for m in self.requests.collect() for s in m.samples))

    def open_streams(self) -> int:
        return int(self.registry.get_sample_value("bioimp_supervisor_stream_clients") or 0)

    def watch(self, fleet: Fleet, rejects: RejectCounter) -> Callable[[], None]:
        """Collect the fleet's figures at each scrape; returns what stops that."""
        collector = FleetCollector(fleet, rejects)
        self.registry.register(collector)
        return lambda: self.registry.unregister(collector)

    def exposition(self) -> bytes:
        return generate_latest(self.registry)
