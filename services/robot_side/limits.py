"""The robot side's own torque rules (safety layer 2), the same for every gateway: whatever the
controller sent, what reaches a motor is saturated to the SafetyLimits, and a joint moving
faster than velocity_max stops the forwarding."""

from __future__ import annotations

from collections.abc import Sequence

from schemas.messages import SafetyLimits


def saturate(
    effort: Sequence[float],
    limits: SafetyLimits,
    position: Sequence[float],
    previous: Sequence[float],
    elapsed_s: float,
) -> tuple[list[float], frozenset[str]]:
    """The gateway's own torque saturation (safety layer 2), whatever the controller did.

    Each torque is clamped to +-effort_max; at or beyond a joint's position limit, torque that
    would push it further out is removed (torque back towards the range still passes); then
    it may differ from ``previous`` (the torque forwarded last) by at most effort_rate_max x
    ``elapsed_s`` (the time since), so even the position rule's cut is a ramp, and is capped
    once more. Returns the torques and which rules acted ("effort", "position", "rate").
    """
    out = []
    acted = set()
    for i in range(len(effort)):
        cap = limits.effort_max[i]
        tau = min(max(effort[i], -cap), cap)
        if tau != effort[i]:
            acted.add("effort")
        if (position[i] <= limits.position_min[i] and tau < 0.0) or (
            position[i] >= limits.position_max[i] and tau > 0.0
        ):
            tau = 0.0
            acted.add("position")
        change = limits.effort_rate_max[i] * elapsed_s
        limited = min(max(tau, previous[i] - change), previous[i] + change)
        if limited != tau:
            acted.add("rate")
        out.append(min(max(limited, -cap), cap))
    return out, frozenset(acted)


def overspeed(velocity: Sequence[float], limits: SafetyLimits) -> int | None:
    """Index of the first joint moving faster than velocity_max, or None."""
    for i in range(len(velocity)):
        if abs(velocity[i]) > limits.velocity_max[i]:
            return i
    return None
