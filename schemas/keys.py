"""Key expressions of the contract: ``bioimp/{robot}/...``.

A robot id is one key chunk: no ``/``, no wildcards, no Zenoh special characters.
"""

from __future__ import annotations

import re
from typing import Final, Literal, get_args

PREFIX: Final = "bioimp"
DEFAULT_ROBOT: Final = "baxter-left"
TELEMETRY_HZ: Final = 50
"""Rate of the telemetry keys: a view of the 1 kHz streams for consumers that are not real
time (supervisor, dashboard), published by the streams' own sources."""
TelemetryStream = Literal["joint_state", "adaptation"]
ServiceName = Literal["controller", "robot", "supervisor", "recorder"]
SERVICES: Final[tuple[ServiceName, ...]] = get_args(ServiceName)

ROBOT_ID_PATTERN: Final = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"
"""A robot id: one key chunk (also the supervisor's ``{robot}`` path parameter)."""
_CHUNK = re.compile(ROBOT_ID_PATTERN)


def check_robot_id(robot: str) -> str:
    if not _CHUNK.fullmatch(robot):
        raise ValueError(
            f"robot id {robot!r} must be one key chunk: 1-64 of [A-Za-z0-9_.-], "
            "starting with a letter or digit"
        )
    return robot


def _key(robot: str, *rest: str) -> str:
    return "/".join((PREFIX, check_robot_id(robot), *rest))


def joint_state(robot: str) -> str:
    return _key(robot, "joint_state")


def joint_command(robot: str) -> str:
    return _key(robot, "joint_command")


def adaptation(robot: str) -> str:
    return _key(robot, "adaptation")


def telemetry(robot: str, stream: TelemetryStream) -> str:
    """``bioimp/{robot}/telemetry/{stream}``: every n-th sample of the stream, <= TELEMETRY_HZ."""
    return _key(robot, "telemetry", stream)


def telemetry_every(rate_hz: float) -> int:
    """Publish one sample in this many for a stream at ``rate_hz`` to stay <= TELEMETRY_HZ."""
    return max(1, int(-(-rate_hz // TELEMETRY_HZ)))


def gains(robot: str) -> str:
    return _key(robot, "gains")


def limits(robot: str) -> str:
    return _key(robot, "limits")


def estop(robot: str) -> str:
    """Engage (put ``EStop(engaged=true)``) and read (a query without payload); never reset."""
    return _key(robot, "estop")


def estop_reset(robot: str) -> str:
    """Reset: a query with ``EStop(engaged=false)``, acked by each side. A key of its own so the
    router's access-control list can let anyone engage but only the supervisor reset."""
    return _key(robot, "estop", "reset")


def scenario(robot: str) -> str:
    return _key(robot, "scenario")


def perturb(robot: str) -> str:
    return _key(robot, "scenario", "perturb")


def status(robot: str, service: ServiceName) -> str:
    return _key(robot, "status", service)


def health(robot: str, service: ServiceName) -> str:
    return _key(robot, "health", service)


def all_health() -> str:
    """Liveliness tokens of every service of every robot."""
    return f"{PREFIX}/*/health/*"


def everything(robot: str | None = None) -> str:
    return f"{PREFIX}/**" if robot is None else _key(robot, "**")


def parse_health(key: str) -> tuple[str, str] | None:
    """``bioimp/{robot}/health/{service}`` -> (robot, service), else None."""
    parts = key.split("/")
    if len(parts) == 4 and parts[0] == PREFIX and parts[2] == "health":
        return parts[1], parts[3]
    return None


def description(robot: str) -> str:
    """The robot's ``RobotDescription``: a query without payload, answered by the robot side."""
    return _key(robot, "description")
