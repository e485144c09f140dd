"""Emulator <-> rosmaster <-> gateway <-> Zenoh <-> the real `bioimp controller`, unchanged.

The controller runs exactly as against a Baxter: `--clock internal` (the law at 1 kHz on the
freshest state, because the robot reports at 100 Hz). `--no-realtime` only keeps a test
process from taking SCHED_FIFO on a shared machine.
"""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

from bioimp.runtime.bus import query, subscribe
from schemas import keys
from schemas.messages import Ack, AdaptationState, SafetyLimits
from schemas.robot import NEUTRAL_POSE
from tests.services.baxter_gateway.ros_stack import (
    STARTUP_S,
    RosMaster,
    Stack,
    start_stack,
    stop_stack,
)
from tests.support import Proc, wait_until

ROBOT = "baxter-left"
HOLD_TOLERANCE = 0.02
"""rad: how close to q0 every joint stays while the controller holds it undisturbed."""
PUSH = "0,0,-15"
"""N, world frame, on the lower forearm for 2 s (SIGUSR1): a firm push down."""
TEST_LIMITS = SafetyLimits(command_timeout_s=0.1, state_timeout_s=0.1, revision=1)
"""Sent to both sides over the limits queryable, as an operator would: on a 2-core machine
shared with other test runs a Python process can stall for tens of ms, and the default 20 ms
would make Baxter drop out of torque mode at random; 100 ms keeps the test deterministic."""


def newest(items: list[AdaptationState]) -> AdaptationState | None:
    return items[-1] if items else None


def test_controller_holds_q0_adapts_under_a_push_and_its_loss_makes_baxter_hold(
    ros_python: str, ros_master: RosMaster, tmp_path: Path
) -> None:
    started: list[Proc] = []
    stack: Stack | None = None
    try:
        stack = start_stack(
            started,
            ros_python,
            ros_master,
            tmp_path,
            emulator_args=("--perturb-force", PUSH),
            controller_args=("--clock", "internal", "--no-realtime"),
        )
        adaptation: list[AdaptationState] = []
        subscribe(
            stack.session,
            keys.adaptation(ROBOT),
            AdaptationState,
            lambda m, _s: adaptation.append(m),
            stack.watch.rejects,
        )
        controller = stack.controller
        assert controller is not None
        controller.wait_output("controller ready", timeout=STARTUP_S)
        acks = query(stack.session, keys.limits(ROBOT), Ack, payload=TEST_LIMITS, timeout=5)
        assert sorted(a.value.side for a in acks if a.value) == ["controller", "robot"]
        events = stack.events
        torque = events.wait("mode", timeout=30, mode="torque")
        assert torque["names"] == list(stack.watch.state.name if stack.watch.state else [])

        # 1. Undisturbed, the controller's torques hold the arm at q0 (the neutral pose).
        def held_window() -> bool:
            window = adaptation[-200:]
            status = stack.watch.status
            return (
                len(window) == 200
                and status is not None
                and status.mode == "torque"
                and all(abs(e) < HOLD_TOLERANCE for a in window for e in a.error)
            )

        wait_until(held_window, 20, "200 ticks in torque mode within 0.02 rad of q0")
        assert adaptation[-1].q_desired == list(NEUTRAL_POSE)
        forwarded = stack.watch.next_status().commands_forwarded or 0
        assert (stack.watch.next_status().commands_forwarded or 0) > forwarded
        k_before = max(adaptation[-1].stiffness)

        # 2. An emulator-side push: the error grows, the law stiffens, the arm comes back.
        mark = events.count()
        stack.emulator.signal(signal.SIGUSR1)
        events.wait("perturbation", after=mark, active=True)
        stiffened = wait_until(
            lambda: (a := newest(adaptation)) and max(a.stiffness) > k_before + 20.0 and a,
            10,
            "the stiffness to rise under the push",
        )
        assert max(abs(e) for e in stiffened.error) > HOLD_TOLERANCE
        events.wait("perturbation", after=mark, active=False)
        wait_until(
            lambda: (a := newest(adaptation)) and max(abs(e) for e in a.error) < HOLD_TOLERANCE,
            15,
            "the arm back at q0 after the push",
        )

        # 3. Kill the controller while Baxter is in torque mode: the gateway stops forwarding
        # and Baxter falls back to holding its angles after its command timeout.
        def in_torque_mode() -> int | None:
            modes = [i for i, e in enumerate(events.all()) if e["event"] == "mode"]
            last = modes[-1] if modes else None
            return last + 1 if last is not None and events.all()[last]["mode"] == "torque" else None

        mark = wait_until(in_torque_mode, 10, "the emulator in torque mode")
        controller.kill()
        status = wait_until(
            lambda: (s := stack.watch.next_status()).mode == "safe" and s, 10, "gateway safe"
        )
        assert status.watchdog_trips >= 1
        assert stack.watch.next_status().commands_forwarded == status.commands_forwarded
        modes = events.matching("mode", mark)
        assert modes, "the emulator did not leave torque mode"
        fallback = modes[-1]
        assert (fallback["mode"], fallback["reason"]) == ("position", "command_timeout")
        assert fallback["timeout_s"] == TEST_LIMITS.command_timeout_s
        assert stack.watch.state is not None
        assert fallback["hold"] == pytest.approx(stack.watch.state.position, abs=0.01)
    finally:
        stop_stack(started, stack)
