"""The ROS 2 side over real rclpy processes on Fast DDS: the emulator (a ros2_control-like arm),
the command watchdog and a client holding the gateway's RosLink, each in its own process."""

from __future__ import annotations

import math

import pytest

from bioimp.arm.figures import ARM_JOINTS
from tests.services.ros2_gateway.conftest import Client, Ros2, events, wait_event
from tests.support import wait_until

pytestmark = pytest.mark.timeout(300)
URDF_ORDER = [j.name for j in ARM_JOINTS]
W2 = URDF_ORDER.index("left_w2")


def states_after(client: Client, count: int, timeout: float = 30.0) -> dict:
    """A state answer once the link has taken ``count`` more states than now."""
    start = client.ask("state", "state")["states"]
    return wait_until(
        lambda: (s := client.ask("state", "state"))["states"] >= start + count and s,
        timeout,
        f"{count} more joint states",
    )


def test_emulator_serves_description_and_states_matched_by_name(ros2: Ros2) -> None:
    ros2.emulator(extra_joints=["gripper_finger"])
    client = ros2.client()
    d = client.ask("description", "description", timeout=60)
    assert d["robot"] == "baxter_left_arm"
    assert d["joints"] == URDF_ORDER  # the URDF's order, though states come alphabetical
    limits = {name: (lo, hi, effort) for name, lo, hi, effort in d["limits"]}
    for joint in ARM_JOINTS:
        assert limits[joint.name] == (joint.lower, joint.upper, joint.effort)
    s = states_after(client, 20)
    assert len(s["position"]) == len(s["velocity"]) == len(s["effort"]) == 7
    assert s["rejects"] == {}  # the extra joint is filtered out, not refused
    assert all(math.isfinite(v) for v in s["position"])


def test_a_command_reaches_the_controller_in_its_order_and_is_held(ros2: Ros2) -> None:
    """One message, then silence: the forward controller keeps applying it (no timeout)."""
    controller_order = list(reversed(URDF_ORDER))
    emulator = ros2.emulator(joints=controller_order, print_commands=True)
    client = ros2.client(command_joints=controller_order)
    client.ask("description", "description", timeout=60)
    q0 = states_after(client, 1)["position"]
    efforts = [0.0] * 7
    efforts[W2] = 1.5
    assert client.ask("send", "sent", efforts=efforts)["refused"] is None
    held = wait_event(emulator, "command")
    assert held["data"] == list(reversed(efforts))  # the controller's joint order
    moved = wait_until(
        lambda: abs((s := client.ask("state", "state"))["position"][W2] - q0[W2]) > 0.2 and s,
        60,
        "W2 to turn under the held effort",
    )
    assert moved["effort"] == efforts  # still applied, reported by name in bioimp's order
    later = states_after(client, 200)
    assert later["effort"] == efforts
    assert len([e for e in events(emulator) if e["event"] == "command"]) == 1


def test_watchdog_zeroes_the_held_effort_when_the_sender_is_killed(ros2: Ros2) -> None:
    emulator = ros2.emulator(print_commands=True)
    watchdog = ros2.watchdog(timeout_s=0.2)
    sender = ros2.client("sender")
    sender.ask("description", "description", timeout=60)
    efforts = [0.0] * 7
    efforts[W2] = 0.5
    sender.ask("stream", "streaming", efforts=efforts, rate_hz=50.0)
    wait_event(watchdog, "armed", width=7)
    wait_event(emulator, "command", data=efforts)
    sender.kill()  # no shutdown path runs: only the robot-side watchdog can act
    wait_event(watchdog, "tripped", width=7)
    wait_event(emulator, "command", data=[0.0] * 7)
    observer = ros2.client("observer")
    observer.ask("description", "description", timeout=60)
    assert states_after(observer, 50)["effort"] == [0.0] * 7
    assert [e["event"] for e in events(watchdog)].count(
        "tripped"
    ) == 1  # its own zero re-arms nothing


def test_closing_the_link_zeroes_the_efforts(ros2: Ros2) -> None:
    emulator = ros2.emulator(print_commands=True)
    client = ros2.client()
    client.ask("description", "description", timeout=60)
    efforts = [0.3] * 7
    client.ask("send", "sent", efforts=efforts)
    seen = wait_event(emulator, "command", data=efforts)
    client.ask("close", "closed")
    wait_event(emulator, "command", after=events(emulator).index(seen) + 1, data=[0.0] * 7)


def test_bad_joint_states_and_efforts_are_refused_and_counted(ros2: Ros2) -> None:
    # A slow emulator and a reliable, deep queue: every message must reach the link to be
    # counted (at 500 Hz a busy rclpy executor skips states, as best effort is meant to).
    emulator = ros2.emulator(print_commands=True, rate_hz=50.0)
    client = ros2.client(state_reliability="reliable", state_depth=100)
    client.ask("description", "description", timeout=60)
    good = {"name": URDF_ORDER, "position": [0.0] * 7, "velocity": [0.0] * 7}
    bad = [
        ("joint_state_missing_joints", {**good, "name": URDF_ORDER[:6] + ["elbow"]}),
        ("joint_state_duplicate_names", {**good, "name": URDF_ORDER[:6] + [URDF_ORDER[0]]}),
        ("joint_state_lengths", {**good, "position": [0.0] * 6}),
        ("joint_state_non_finite", {**good, "velocity": [0.0] * 6 + [math.nan]}),
        ("joint_state_non_finite", {**good, "position": [math.inf] + [0.0] * 6}),
    ]
    for _, message in bad:
        client.ask("raw_state", "published", **message)
    expected = {"joint_state_missing_joints": 1, "joint_state_duplicate_names": 1,
                "joint_state_lengths": 1, "joint_state_non_finite": 2}  # fmt: skip
    s = wait_until(
        lambda: (s := client.ask("state", "state"))["rejects"] == expected and s,
        30,
        f"the link to count {expected}",
    )
    assert all(math.isfinite(v) for v in s["position"])
    assert states_after(client, 20)["rejects"] == expected  # good states still flow
    for efforts, reason in (([0.1] * 6, "effort_length"), ([math.nan] * 7, "effort_non_finite")):
        assert client.ask("send", "sent", efforts=efforts)["refused"] == reason
    assert client.ask("send", "sent", efforts=[0.0] * 7)["refused"] is None
    wait_event(emulator, "command", data=[0.0] * 7)  # only the valid one reached it
    assert [e for e in events(emulator) if e["event"] in ("command", "refused")] == [
        {"event": "command", "data": [0.0] * 7}
    ]


def test_the_emulated_forward_controller_refuses_like_ros2_controllers(ros2: Ros2) -> None:
    """NaN is dropped (the held command stays); a wrong length fails the update, the manager
    deactivates the controller, the hardware applies zero and later commands are ignored."""
    emulator = ros2.emulator(print_commands=True)
    client = ros2.client()
    client.ask("description", "description", timeout=60)
    client.ask("raw_command", "published", data=[0.2] * 7)
    wait_event(emulator, "command", data=[0.2] * 7)
    client.ask("raw_command", "published", data=[0.2] * 6 + [math.nan])
    wait_event(emulator, "refused", reason="non_finite")
    assert states_after(client, 20)["effort"] == [0.2] * 7
    client.ask("raw_command", "published", data=[0.2] * 3)
    wait_event(emulator, "controller_deactivated", reason="command_length")
    assert states_after(client, 20)["effort"] == [0.0] * 7
    client.ask("raw_command", "published", data=[0.4] * 7)
    wait_event(emulator, "refused", reason="inactive")
    assert states_after(client, 20)["effort"] == [0.0] * 7
