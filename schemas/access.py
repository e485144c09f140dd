"""Who may do what: the bus's identities (certificate common names) and the REST API's roles."""

from __future__ import annotations

from typing import Final, Literal

Identity = Literal["controller", "robot", "supervisor", "recorder", "operator"]
IDENTITIES: Final[tuple[Identity, ...]] = (
    "controller",
    "robot",
    "supervisor",
    "recorder",
    "operator",
)
"""Common names the router's access-control list knows (bioimp.ops.secure). ``robot`` is the robot
side (sim or gateway); ``operator`` is a console or monitor: it reads and may engage the e-stop."""

Role = Literal["viewer", "operator", "admin"]
ROLES: Final[tuple[Role, ...]] = ("viewer", "operator", "admin")
"""REST token roles, each including the ones before it: viewer reads (and the telemetry
stream); operator also changes gains, limits, presets and the e-stop; admin also lists tokens."""
DEFAULT_ROLE: Final[Role] = "operator"
"""Of a token configured without one (``name:token``): what every token could do before roles."""


def allows(role: Role, needed: Role) -> bool:
    return ROLES.index(role) >= ROLES.index(needed)
