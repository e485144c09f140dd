"""The ROS 2 gateway over real processes: a Zenoh router, the ros2_control emulator and the
command watchdog (rclpy on Fast DDS), `bioimp ros2-gateway` and the unchanged `bioimp
controller` (`--clock internal`, as against any robot reporting below 1 kHz).

Bad ROS messages (wrong names, lengths, NaN) are refused by the link the gateway embeds; that is
tested once, in test_ros2_link.py, not again here."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

import pytest

from bioimp.runtime.bus import SAFETY, Publisher, open_session, query, subscribe
from bioimp.runtime.settings import ServiceSettings
from schemas import keys
from schemas.description import RobotDescription
from schemas.messages import Ack, AdaptationState, EStop, Gains, SafetyLimits
from schemas.robot import NEUTRAL_POSE, joint_names
from tests.services.baxter_gateway.ros_stack import Watch
from tests.services.ros2_gateway.conftest import STARTUP_S, Ros2, events, wait_event
from tests.support import REPO, Proc, on_free_port, wait_until

pytestmark = pytest.mark.timeout(600)
ROBOT = "baxter-left"
HOLD_TOLERANCE = 0.02
"""rad: how close to q0 every joint stays while the controller holds it undisturbed."""
PUSH_N = [0.0, 0.0, -15.0]
"""N, world frame, on the arm's last link for 2 s (SIGUSR1): a firm push down."""
TEST_LIMITS = SafetyLimits(command_timeout_s=0.3, state_timeout_s=0.3, revision=1)
"""Sent to both sides as an operator would: the link's rclpy executor on a shared 2-core
machine (load average 15-17) stalls for 100-150 ms at times, which tripped 100 ms watchdogs
on both sides often enough to leave the arm off q0 after the push."""
ZERO = [0.0] * 7
NODE = "bioimp_gateway"


def test_without_rclpy_the_gateway_says_how_to_get_it() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "bioimp.cli", "ros2-gateway"], capture_output=True, text=True,
        cwd=REPO, timeout=120,
    )  # fmt: skip
    assert done.returncode == 3, done.stderr
    assert "cannot import ROS 2" in done.stderr and ".venv-ros2" in done.stderr


def start_router(procs: Callable[..., Proc]) -> str:
    """A Zenoh router on a free loopback port; its endpoint."""

    def on(port: int) -> str:
        endpoint = f"tcp/127.0.0.1:{port}"
        procs("router", "--listen", endpoint, name="router").wait_output("router ready", STARTUP_S)
        return endpoint

    return on_free_port(on)


def test_the_loop_closes_through_the_emulator_and_each_death_ends_in_zero_effort(
    ros2: Ros2, procs: Callable[..., Proc]
) -> None:
    router = start_router(procs)
    emulator = ros2.emulator(
        perturb_force=PUSH_N
    )  # 500 Hz: at 100 Hz its explicit damping is unstable
    gateway = procs(
        "ros2-gateway", "--connect", router, name="gateway", env=ros2.env, python=ros2.python
    )
    controller_args = ("controller", "--connect", router, "--clock", "internal", "--no-realtime")
    controller = procs(*controller_args, name="controller")
    session = open_session(ServiceSettings(connect=[router]), wait_s=10)
    watch = Watch(session, ROBOT)
    adaptation: list[AdaptationState] = []
    subscriber = subscribe(
        session, keys.adaptation(ROBOT), AdaptationState, lambda m, _s: adaptation.append(m),
        watch.rejects,
    )  # fmt: skip
    try:
        controller.wait_output("controller ready", timeout=STARTUP_S)
        wait_until(lambda: watch.state, STARTUP_S, "a JointState from the gateway")
        # Limits are checked against the arm's description: the gateway has it once ROS served
        # /robot_description (until then a set is refused, nothing to check the caps against).
        wait_until(
            lambda: [r for r in query(session, keys.description(ROBOT), RobotDescription) if r.value],
            STARTUP_S, "the gateway's description",
        )  # fmt: skip
        acks = query(session, keys.limits(ROBOT), Ack, payload=TEST_LIMITS, timeout=5)
        assert sorted(a.value.side for a in acks if a.value) == ["controller", "robot"]

        # 1. The loop closes: the controller's efforts reach the emulated arm and hold q0.
        def held() -> bool:
            window, status = adaptation[-200:], watch.status
            return (
                len(window) == 200 and status is not None and status.mode == "torque"
                and all(abs(e) < HOLD_TOLERANCE for a in window for e in a.error)
            )  # fmt: skip

        # The arm's effort as the emulator reports it applied: the commands arrive.
        wait_until(lambda: watch.state and watch.state.effort != ZERO, 60, "efforts applied")
        wait_until(held, 60, "200 ticks in torque mode within 0.02 rad of q0")
        assert adaptation[-1].q_desired == list(NEUTRAL_POSE)
        status = watch.next_status()
        assert status.backend == "ros2" and status.ros_connected
        assert (watch.next_status().commands_forwarded or 0) > (status.commands_forwarded or 0)
        # 2. An e-stop: latched, zero at the arm; reset, the controller's commands flow again.
        estop = Publisher(session, keys.estop(ROBOT), EStop, SAFETY)
        estop.put(
            EStop(seq=0, stamp_ns=time.time_ns(), engaged=True, reason="test", source="pytest")
        )
        wait_until(lambda: watch.next_status().mode == "estop", 15, "e-stop latched")
        wait_until(lambda: watch.state and watch.state.effort == ZERO, 15, "zero at the arm")
        reset = EStop(seq=1, stamp_ns=time.time_ns(), engaged=False, source="pytest")
        acks = query(session, keys.estop_reset(ROBOT), Ack, reset, timeout=5)
        assert "robot" in {a.value.side for a in acks if a.value}
        wait_until(held, 60, "torque mode at q0 after the reset")

        # 3. The controller killed: the shell's watchdog trips and the gateway commands zero.
        controller.kill()
        safe = wait_until(
            lambda: (s := watch.next_status()).mode == "safe" and s, 15, "gateway safe"
        )
        wait_until(lambda: watch.state and watch.state.effort == ZERO, 15, "zero at the arm")
        assert safe.watchdog_trips >= 1 and safe.limit_ticks.get("zeroed", 0) >= 1
        forwarded = watch.next_status().commands_forwarded
        assert watch.next_status().commands_forwarded == forwarded

        # 4. A controller again, then the gateway killed: the ROS-side watchdog (started only
        # now, so that step 3 shows the gateway's own zero) zeroes.
        watchdog = ros2.watchdog(timeout_s=0.3)
        procs(*controller_args, name="controller-2")
        wait_until(lambda: watch.next_status().mode == "torque", 60, "torque mode again")
        wait_event(watchdog, "armed", width=7)
        observer = ros2.client("observer")
        observer.ask("description", "description", timeout=60)
        wait_until(lambda: observer.ask("state", "state")["effort"] != ZERO, 30, "efforts held")
        names = ["robot", "controller", "joints", "command_joints", "state_rate_hint_hz"]
        params = observer.ask("params", "params", 90, node="bioimp_gateway", names=names)
        assert params["values"] == [
            ROBOT, "effort_controller", list(joint_names("left")), list(joint_names("left")),
            100.0,
        ]  # fmt: skip
        # 5. A force on the emulated arm: the error grows and the law stiffens through the bridge,
        # and after it the arm comes back to q0. (Through the bridge before its hot path had a
        # node of its own and one command per state, the stiffened loop could oscillate on a
        # loaded machine: docs/ros2.md, "The push test".)
        k_before = max(adaptation[-1].stiffness)
        mark = len(events(emulator))
        emulator.signal(signal.SIGUSR1)
        wait_event(emulator, "perturbation", mark, active=True)
        stiffened = wait_until(
            lambda: adaptation and max(adaptation[-1].stiffness) > k_before + 20.0
            and adaptation[-1],
            30, "the stiffness to rise under the push",
        )  # fmt: skip
        assert max(abs(e) for e in stiffened.error) > HOLD_TOLERANCE
        wait_event(emulator, "perturbation", mark, active=False)
        wait_until(held, 90, "200 ticks in torque mode within 0.02 rad of q0 after the push")
        wait_until(lambda: observer.ask("state", "state")["effort"] != ZERO, 30, "efforts again")

        # 6. The gateway killed: the ROS-side watchdog zeroes.
        mark = len(events(watchdog))  # a trip on an earlier stall does not count
        gateway.kill()
        wait_event(watchdog, "tripped", mark, width=7)
        wait_until(lambda: observer.ask("state", "state")["effort"] == ZERO, 30, "zero at the arm")
    finally:
        subscriber.undeclare()
        watch.close()
        session.close()


def controller_gains(session: Any) -> Gains:
    replies = query(session, keys.gains(ROBOT), Gains, timeout=5)
    gains = next((r.value for r in replies if r.value is not None), None)
    assert gains is not None, "no gains from the controller"
    return gains


def test_gains_are_ros2_parameters_acked_by_the_controller_and_adaptation_is_on_ros2(
    ros2: Ros2, procs: Callable[..., Proc]
) -> None:
    router = start_router(procs)
    ros2.emulator()
    procs("ros2-gateway", "--connect", router, name="gateway", env=ros2.env, python=ros2.python)
    controller = procs(
        "controller", "--connect", router, "--clock", "internal", "--no-realtime",
        name="controller",
    )  # fmt: skip
    controller.wait_output("controller ready", timeout=STARTUP_S)
    client = ros2.client("user")
    session = open_session(ServiceSettings(connect=[router]), wait_s=10)
    try:
        # The parameters mirror the controller's gains.
        before = controller_gains(session)
        names = ["gains.k_max", "gains.pi", "gains.q_desired", "gains.revision"]
        expected = [before.k_max, before.pi, before.q_desired, before.revision]
        wait_until(
            lambda: client.ask("params", "params", 90, node=NODE, names=names)["values"]
            == expected,
            90, "the gains parameters to mirror the controller's",
        )  # fmt: skip

        # The law's adaptation, by joint name, on ~/impedance (K, D, u) and ~/tracking (e, tau).
        client.ask("subscribe_telemetry", "subscribed", node=NODE)
        seen = wait_until(
            lambda: (t := client.ask("telemetry", "telemetry")).get("tracking") and t, 60,
            "~/impedance and ~/tracking",
        )  # fmt: skip
        for topic in ("impedance", "tracking"):
            assert seen[topic]["name"] == list(joint_names("left"))
            assert all(len(seen[topic][f]) == 7 for f in ("position", "velocity", "effort"))
        stiffness = seen["impedance"]["position"]
        assert all(
            lo <= k <= hi for k, lo, hi in zip(stiffness, before.k_min, before.k_max, strict=True)
        )

        # A valid set reaches the controller, acked (checked over Zenoh), and the mirror follows.
        k_max = [150.0] * 7
        done = client.ask("set_params", "set", 90, node=NODE, params={"gains.k_max": k_max})
        assert done["results"] == [{"successful": True, "reason": ""}]
        after = controller_gains(session)
        assert after.k_max == k_max and after.revision == before.revision + 1
        assert after.model_dump(exclude={"k_max", "revision"}) == before.model_dump(
            exclude={"k_max", "revision"}
        )
        wait_until(
            lambda: client.ask("params", "params", node=NODE, names=["gains.revision"])["values"]
            == [after.revision],
            30, "gains.revision to follow",
        )  # fmt: skip

        # Invalid sets: refused with the broken rule as the reason; nothing changes anywhere.
        refused = {
            "gains.k_min": ([500.0] * 7, "gains.k_min.0 (value_error)"),
            "gains.eta": ([-1.0] * 7, "gains.eta.0 (greater_than_equal)"),
            "gains.pi": (float("nan"), "gains.pi (finite_number)"),
            "gains.alpha": ([0.1] * 6, "alpha: 6 values, the gains are for 7 joints"),
            "gains.revision": (7, "read-only"),
        }
        for name, (value, reason) in refused.items():
            done = client.ask("set_params", "set", 90, node=NODE, params={name: value})
            [result] = done["results"]
            assert not result["successful"] and reason in result["reason"], (name, result)
        # The controller's own rule (damping unstable at its rate): its refusal, by its fields.
        done = client.ask("set_params", "set", 90, node=NODE, params={"gains.eta": [100.0] * 7})
        [result] = done["results"]
        assert not result["successful"], result
        assert result["reason"].startswith("controller refused (unstable) at gains.eta.0"), result
        assert controller_gains(session) == after
        params = client.ask("params", "params", node=NODE, names=["gains.k_min", "gains.eta"])
        assert params["values"] == [after.k_min, after.eta]
    finally:
        session.close()
