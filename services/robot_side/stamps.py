"""When each JointState a robot side published went out: a command's state age, for every
gateway's stale-state rule."""

from __future__ import annotations


class StateStamps:
    """When each recent JointState went out, by seq, to tell how old a command's state is."""

    def __init__(self, size: int = 1024) -> None:
        self._at = [0] * size
        self._last = -1

    def record(self, seq: int, monotonic_ns: int) -> None:
        self._at[seq % len(self._at)] = monotonic_ns
        self._last = seq

    @property
    def last_seq(self) -> int:
        return self._last

    def age_s(self, seq: int, now_ns: int) -> float | None:
        """Seconds since state ``seq`` was published; None if it is unknown (future or too old)."""
        if seq > self._last or self._last - seq >= len(self._at):
            return None
        return (now_ns - self._at[seq % len(self._at)]) / 1e9
