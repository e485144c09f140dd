"""The forwarding book both gateways keep: missed commands, over-speed, staleness, the rate
limit's reference (pure: no process, no bus)."""

from __future__ import annotations

from schemas.messages import SafetyLimits
from services.robot_side.forwarding import Forwarding

MS = 1_000_000
STILL = [0.0] * 7
LIMITS = SafetyLimits()


def test_a_state_without_a_command_since_the_last_is_a_missed_command_in_torque_mode() -> None:
    book = Forwarding(0.01, 7)
    book.state_in(0, 0, STILL, LIMITS, torque=False)
    book.state_in(1, 10 * MS, STILL, LIMITS, torque=False)
    assert book.missed_commands == 0, "safe mode misses nothing"
    book.state_in(2, 20 * MS, STILL, LIMITS, torque=True)
    assert book.missed_commands == 1
    efforts, acted = book.saturated([1.0] * 7, LIMITS, STILL, 21 * MS, torque=True)
    book.sent(efforts, acted, 21 * MS)
    book.state_in(3, 30 * MS, STILL, LIMITS, torque=True)
    assert book.missed_commands == 1, "a command came between states 2 and 3"
    assert book.counters()["steps"] == 4 and book.counters()["commands_forwarded"] == 1


def test_overspeed_is_reported_and_counted_in_torque_mode_only() -> None:
    fast = [0.0, 0.0, -1.6, 0.0, 0.0, 0.0, 0.0]  # E0 over its 1.5 rad/s
    book = Forwarding(0.01, 7)
    assert book.state_in(0, 0, fast, LIMITS, torque=False) is None
    assert book.state_in(1, 10 * MS, fast, LIMITS, torque=True) == 2
    assert book.limit_ticks == {"velocity": 1}


def test_a_command_is_refused_by_closing_estop_then_its_state_age() -> None:
    limits = SafetyLimits(state_timeout_s=0.01)
    book = Forwarding(0.001, 7)  # 5 periods = 5 ms < 10 ms: state_timeout_s rules
    book.state_in(0, 0, STILL, limits, torque=False)
    assert book.refusal(0, 5 * MS, limits, closing=False, estop=False) is None
    assert book.refusal(0, 20 * MS, limits, closing=False, estop=False) == "stale_state"
    assert book.refusal(1, 5 * MS, limits, closing=False, estop=False) == "unknown_state"
    assert book.refusal(0, 5 * MS, limits, closing=False, estop=True) == "estop_latched"
    assert book.refusal(0, 5 * MS, limits, closing=True, estop=True) == "shutting_down"
    slow = Forwarding(0.01, 7)  # a 100 Hz robot: fresh for 5 periods, 50 ms
    assert slow.fresh_s(limits) == 0.05


def test_the_rate_limit_starts_from_zero_one_state_period_before_torque_mode() -> None:
    limits = SafetyLimits(effort_rate_max=[1000.0] * 7)  # 10 Nm per 10 ms period
    book = Forwarding(0.01, 7)
    first, acted = book.saturated([50.0] * 7, limits, STILL, 0, torque=False)
    assert first[0] == 10.0 and "rate" in acted
    book.sent(first, acted, 0)
    second, _ = book.saturated([50.0] * 7, limits, STILL, 2 * MS, torque=True)
    assert second[0] == 12.0, "from the torque forwarded last, 2 ms later"
    book.zeroed()
    assert book.last_efforts == STILL
