"""A command watchdog that lives in the robot's ROS graph, beside the controller manager, so a
bridge that dies (killed, hung, cut off) is still caught: a forward controller holds the last
effort forever, so when ``<controller>/commands`` falls silent for ``timeout_s`` after a
non-zero command, this node publishes zero efforts of the same length once (docs/ros2.md).

    .venv-ros2/bin/python -m services.ros2_gateway.watchdog --ros-args -p timeout_s:=0.1

Zero commands never re-arm it: they are the safe state already (and its own zero command comes
back to its own subscription). Parameters: ``controller``, ``timeout_s``. Test hooks: JSON lines
on stdout: ready, tripped (the length zeroed), armed (commands flow again).
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Float64MultiArray

from services.ros2_gateway.events import emit
from services.ros2_gateway.ros_link import qos


class Watchdog(Node):
    def __init__(self) -> None:
        super().__init__("bioimp_command_watchdog")
        controller = str(self.declare_parameter("controller", "effort_controller").value)
        self.timeout_ns = int(float(self.declare_parameter("timeout_s", 0.1).value) * 1e9)
        if not 0 < self.timeout_ns <= 10_000_000_000:
            raise SystemExit("timeout_s must be in (0, 10]")
        name = f"{controller}/commands"
        self.publisher = self.create_publisher(Float64MultiArray, name, qos("reliable", 1))
        self.create_subscription(Float64MultiArray, name, self.on_command, qos("reliable", 1))
        self.last_ns = 0
        self.width = 0
        self.armed = False
        # Checked at a fifth of the timeout: a silence is caught within 1.2 timeouts.
        self.create_timer(self.timeout_ns / 5e9, self.check)
        emit("ready", topic=self.resolve_topic_name(name), timeout_s=self.timeout_ns / 1e9)

    def on_command(self, msg: Any) -> None:
        if not any(msg.data):
            return
        self.last_ns = time.monotonic_ns()
        self.width = len(msg.data)
        if not self.armed:
            self.armed = True
            emit("armed", width=self.width)

    def check(self) -> None:
        if self.armed and time.monotonic_ns() - self.last_ns > self.timeout_ns:
            self.armed = False
            self.publisher.publish(Float64MultiArray(data=[0.0] * self.width))
            emit("tripped", width=self.width)


def main(argv: Sequence[str] | None = None) -> int:
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    node = Watchdog()
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
