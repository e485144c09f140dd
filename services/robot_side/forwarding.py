"""The torque-forwarding book every gateway keeps alike: how each robot state is taken in and
each command forwarded, whatever the link to the robot (ROS 1, ROS 2).

The gateway holds its own lock around every call; ``Forwarding`` holds none.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from bioimp.runtime.timing import Window
from schemas.messages import SafetyLimits
from services.robot_side.limits import overspeed, saturate
from services.robot_side.shell import CommandWatchdog
from services.robot_side.stamps import StateStamps


class Forwarding:
    """States in, torques out: numbering, staleness, the rate limit's reference and counters.

    ``state_period_s``: the robot's state period (from the gateway's rate hint), the rate
    limit's elapsed time for the first torque forwarded after safe mode; ``n`` its joints.
    """

    def __init__(self, state_period_s: float, n: int) -> None:
        self.state_period_s = state_period_s
        self.n = n
        self.stamps = StateStamps()
        self.watchdog = CommandWatchdog()
        """Fed (monotonic ns) by every forwarded command."""
        self.last_efforts = [0.0] * self.n
        """The torques forwarded last (in torque mode): the rate limit's reference."""
        self.steps = self.forwarded = self.missed_commands = 0
        self.limit_ticks: dict[str, int] = {}
        self.state_delay = Window()
        self._forwarded_since_state = True

    def state_in(
        self, seq: int, now_ns: int, velocity: Sequence[float], limits: SafetyLimits, torque: bool
    ) -> int | None:
        """Take state ``seq`` in. In torque mode: count a command missed since the last state,
        and return the index of a joint over velocity_max (the gateway stops forwarding)."""
        self.stamps.record(seq, now_ns)
        self.steps += 1
        if torque and not self._forwarded_since_state:
            self.missed_commands += 1
        self._forwarded_since_state = False
        fast = overspeed(velocity, limits) if torque else None
        if fast is not None:
            self.limit_ticks["velocity"] = self.limit_ticks.get("velocity", 0) + 1
        return fast

    def state_out(self, published_ns: int, robot_stamp_ns: int) -> None:
        """The state went out on Zenoh at ``published_ns``; the robot stamped it (0: no stamp)."""
        if robot_stamp_ns > 0:
            self.state_delay.add(max(published_ns - robot_stamp_ns, 0))

    def fresh_s(self, limits: SafetyLimits) -> float:
        """How old a robot state may be to command from: state_timeout_s, or 5 state periods
        if longer (a slower robot must not trip it between two states)."""
        return max(limits.state_timeout_s, 5.0 * self.state_period_s)

    def refusal(
        self, state_seq: int, now_ns: int, limits: SafetyLimits, *, closing: bool, estop: bool
    ) -> str | None:
        """The first rules every gateway checks before forwarding a command computed from state
        ``state_seq``: the counter label of the one it breaks, or None."""
        if closing:
            return "shutting_down"
        if estop:
            return "estop_latched"
        age = self.stamps.age_s(state_seq, now_ns)
        if age is None:
            return "unknown_state"
        return "stale_state" if age > self.fresh_s(limits) else None

    def saturated(
        self,
        effort: Sequence[float],
        limits: SafetyLimits,
        position: Sequence[float],
        now_ns: int,
        torque: bool,
    ) -> tuple[list[float], frozenset[str]]:
        """``effort`` under the gateway's saturation, rate-limited from the torque forwarded last
        (entering torque mode: from zero, one state period ago)."""
        if torque:
            previous, elapsed_s = self.last_efforts, (now_ns - self.watchdog.last) / 1e9
        else:
            previous, elapsed_s = [0.0] * self.n, self.state_period_s
        return saturate(effort, limits, position, previous, elapsed_s)

    def sent(self, efforts: list[float], acted: frozenset[str], now_ns: int) -> None:
        """``efforts`` (from ``saturated``) were forwarded at ``now_ns``."""
        self.last_efforts = efforts
        for kind in acted:
            self.limit_ticks[kind] = self.limit_ticks.get(kind, 0) + 1
        self.watchdog.fed(now_ns)
        self.forwarded += 1
        self._forwarded_since_state = True

    def zeroed(self) -> None:
        """The robot was told zero torque (or to hold): the rate limit starts from zero."""
        self.last_efforts = [0.0] * self.n

    def counters(self) -> dict[str, Any]:
        """The RobotStatus fields this book fills."""
        return {
            "steps": self.steps,
            "lateness": self.state_delay.summary(),
            "missed_commands": self.missed_commands,
            "watchdog_trips": self.watchdog.trips,
            "limit_ticks": dict(self.limit_ticks),
            "commands_forwarded": self.forwarded,
        }
