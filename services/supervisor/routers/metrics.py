"""Prometheus text exposition: requests, acks, e-stops, the latest controller/robot figures."""

from __future__ import annotations

from collections.abc import Iterable

from fastapi import APIRouter
from fastapi.responses import PlainTextResponse

from services.supervisor.core import Supervisor
from services.supervisor.deps import READ, SupervisorDep, json_errors

router = APIRouter(tags=["metrics"], dependencies=READ)
CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"


def _labels(**labels: object) -> str:
    if not labels:
        return ""
    inner = ",".join(
        f'{k}="{str(v).replace(chr(92), chr(92) * 2).replace(chr(34), chr(92) + chr(34))}"'
        for k, v in labels.items()
    )
    return "{" + inner + "}"


class Exposition:
    def __init__(self) -> None:
        self.lines: list[str] = []

    def family(
        self,
        name: str,
        kind: str,
        help_text: str,
        samples: Iterable[tuple[dict[str, object], float]],
    ) -> None:
        self.lines.append(f"# HELP {name} {help_text}")
        self.lines.append(f"# TYPE {name} {kind}")
        for labels, value in samples:
            self.lines.append(f"{name}{_labels(**labels)} {float(value)!r}")

    def text(self) -> str:
        return "\n".join(self.lines) + "\n"


def render(sup: Supervisor) -> str:
    out = Exposition()
    m = sup.metrics
    out.family(
        "bioimp_supervisor_requests_total",
        "counter",
        "HTTP requests by route and status.",
        ((dict(method=k[0], route=k[1], status=k[2]), v) for k, v in sorted(m.requests.items())),
    )
    out.family(
        "bioimp_supervisor_replies_total",
        "counter",
        "Replies to the supervisor's set queries by kind, side and result (ack or error code).",
        ((dict(kind=k[0], side=k[1], result=k[2]), v) for k, v in sorted(m.replies.items())),
    )
    links = sorted(sup.fleet.links.items())
    out.family(
        "bioimp_supervisor_estops_total",
        "counter",
        "E-stop engagements seen, by robot.",
        ((dict(robot=r), link.estops) for r, link in links),
    )
    out.family(
        "bioimp_supervisor_samples_received_total",
        "counter",
        "Telemetry samples that reached the supervisor (the <= 50 Hz telemetry/* keys).",
        (
            (dict(robot=r, stream=name), raw.received)
            for r, link in links
            for name, raw in (("joint_state", link.joint_state), ("adaptation", link.adaptation))
        ),
    )
    out.family(
        "bioimp_estop_engaged",
        "gauge",
        "The supervisor's e-stop latch (1 engaged).",
        ((dict(robot=r), int(link.latch().engaged)) for r, link in links),
    )
    out.family(
        "bioimp_service_alive",
        "gauge",
        "Liveliness token present (1) per robot and service.",
        (
            (dict(robot=r, service=s), int(alive))
            for r in sup.fleet.robots()
            for s, alive in sup.fleet.services(r).items()
        ),
    )
    out.family(
        "bioimp_supervisor_stream_clients",
        "gauge",
        "Open telemetry WebSockets.",
        [({}, m.stream_clients)],
    )
    out.family(
        "bioimp_supervisor_stream_frames_total",
        "counter",
        "Telemetry frames sent.",
        [({}, m.frames_sent)],
    )
    out.family(
        "bioimp_supervisor_rejected_total",
        "counter",
        "Rejected bus inputs by reason.",
        ((dict(reason=k), v) for k, v in sorted(sup.rejects.snapshot().items())),
    )
    controller = [(r, link.controller_status) for r, link in links if link.controller_status]
    figures = {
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
    for name, (kind, help_text, get) in figures.items():
        out.family(
            f"bioimp_controller_{name}{'_total' if kind == 'counter' else ''}",
            kind,
            help_text,
            ((dict(robot=r), get(s)) for r, s in controller),
        )
    robot = [(r, link.robot_status) for r, link in links if link.robot_status]
    robot_figures = {
        "steps": ("counter", "Physics steps or states published.", lambda s: s.steps),
        "real_time_factor": (
            "gauge",
            "Simulated / wall time.",
            lambda s: s.real_time_factor or 0.0,
        ),
        "missed_commands": (
            "counter",
            "States without a command in time.",
            lambda s: s.missed_commands,
        ),
        "watchdog_trips": ("counter", "Command watchdog trips.", lambda s: s.watchdog_trips),
        "limits_revision": ("gauge", "Limits revision in force.", lambda s: s.limits_revision),
    }
    for name, (kind, help_text, get) in robot_figures.items():
        out.family(
            f"bioimp_robot_{name}{'_total' if kind == 'counter' else ''}",
            kind,
            help_text,
            ((dict(robot=r), get(s)) for r, s in robot),
        )
    return out.text()


@router.get(
    "/metrics",
    response_class=PlainTextResponse,
    responses={
        200: {
            "content": {CONTENT_TYPE: {"schema": {"type": "string"}}},
            "description": "Prometheus text.",
        },
        **json_errors(401, 403, 422),
    },
)
def metrics(supervisor: SupervisorDep) -> PlainTextResponse:
    """Prometheus text format 0.0.4."""
    return PlainTextResponse(render(supervisor), media_type=CONTENT_TYPE)
