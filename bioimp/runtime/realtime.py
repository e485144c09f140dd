"""Real-time setup where the process is allowed it, and a drift-free deadline timer."""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import time
from collections.abc import Callable

MCL_CURRENT, MCL_FUTURE = 1, 2
LOOP_PRIORITY = 80
"""SCHED_FIFO priority of a 1 kHz loop thread (the sim's stepping, the controller's loop)."""
IO_PRIORITY = 70
"""SCHED_FIFO priority of everything on the loop's data path that is not the loop: the
router and each realtime service's Zenoh threads, where every state and command is received,
decoded (holding the GIL) and sent. Left at SCHED_OTHER they wait behind any busy process
and the loop with them: on a loaded 2-core machine 76-91 % of the states were answered in
time with them at SCHED_OTHER, 99.5 % at SCHED_FIFO 70 (docs/benchmarks.md). Below
LOOP_PRIORITY so a burst of traffic never preempts a tick."""


def _sched_fifo(priority: int) -> str:
    """SCHED_FIFO for the calling thread (and the threads it starts later), or why not."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return f"SCHED_FIFO:{priority}"
    except (PermissionError, OSError, AttributeError) as exc:
        return f"SCHED_OTHER (SCHED_FIFO refused: {type(exc).__name__})"


def prioritise_io(priority: int = IO_PRIORITY) -> str:
    """SCHED_FIFO for the calling thread and every thread it starts from now on.

    Call it before opening the Zenoh session: Zenoh's runtime threads are created then and
    inherit the creating thread's policy. Falls back to SCHED_OTHER where not permitted.
    """
    return f"io {_sched_fifo(priority)}"


def acquire_realtime(
    priority: int = LOOP_PRIORITY, *, lock_memory: bool = True, freeze_gc: bool = True
) -> str:
    """Try SCHED_FIFO, mlockall and a frozen GC; return what was obtained, e.g. for status.

    Each step falls back cleanly: in a container without CAP_SYS_NICE the scheduler stays
    SCHED_OTHER and the report says so.
    """
    got = [_sched_fifo(priority)]
    if lock_memory:
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
                got.append("mlockall")
            else:
                got.append(f"no mlockall (errno {ctypes.get_errno()})")
        except OSError:
            got.append("no mlockall")
    got.append(hold_wakeup_latency())
    if freeze_gc:
        gc.collect()
        gc.freeze()
        gc.disable()
        got.append("gc frozen")
    return ", ".join(got)


_wakeup_latency_fd: int | None = None
"""Held open for the process's life: the kernel keeps the PM QoS request while it is open."""


def hold_wakeup_latency() -> str:
    """Ask the kernel to keep idle CPUs out of sleep states slower to leave than 0 us, for as
    long as this process runs (PM QoS through /dev/cpu_dma_latency, as cyclictest does).

    An idle CPU in a halt state needs an interrupt (in a VM: an exit to the host) to wake,
    which is most of a cross-CPU hand-off's ~100 us here; a polling idle CPU sees the
    wake-up at once. Costs an idle CPU its power saving. Needs root or CAP_SYS_ADMIN-like
    access to the device; refused quietly elsewhere (containers without the device).
    """
    global _wakeup_latency_fd
    if _wakeup_latency_fd is not None:
        return "cpu wake-up latency 0 us"
    try:
        fd = os.open("/dev/cpu_dma_latency", os.O_WRONLY)
    except OSError as exc:
        return f"no cpu wake-up latency request ({type(exc).__name__})"
    os.write(fd, (0).to_bytes(4, "little", signed=True))
    _wakeup_latency_fd = fd
    return "cpu wake-up latency 0 us"


def spin_default() -> float:
    """The DeadlineTimer's spin before a deadline: 200 us, or none for a process pinned to
    one CPU, which shares that CPU with its partner (``pair_placement``): a spin there would
    take the CPU from the partner, whose answer the deadline is waiting for."""
    return 0.0 if len(os.sched_getaffinity(0)) == 1 else 0.0002


class DeadlineTimer:
    """Ticks on absolute deadlines t0 + n*period, so it never drifts.

    It sleeps until ``spin_s`` (default ``spin_default()``) before each deadline and spins
    the rest; a tick that starts
    late does not shift the later deadlines. If it falls more than one period behind it skips
    the missed deadlines and counts them.
    """

    def __init__(
        self,
        period_s: float,
        spin_s: float | None = None,
        clock: Callable[[], int] = time.perf_counter_ns,
    ) -> None:
        self.period_ns = int(round(period_s * 1e9))
        self.spin_ns = int((spin_default() if spin_s is None else spin_s) * 1e9)
        self._clock = clock
        self._next = clock() + self.period_ns
        self.missed = 0

    def wait(self) -> int:
        """Block until the next deadline; return its lateness in ns (>= 0)."""
        deadline = self._next
        now = self._clock()
        remaining = deadline - now - self.spin_ns
        if remaining > 0:
            time.sleep(remaining / 1e9)
        while (now := self._clock()) < deadline:
            pass
        lateness = now - deadline
        self._next = deadline + self.period_ns
        if now - self._next >= 0:
            skipped = (now - self._next) // self.period_ns + 1
            self.missed += int(skipped)
            self._next += int(skipped) * self.period_ns
        return lateness
