"""Run by ``bioimp bench ros2`` under the ROS 2 interpreter: prints every ``~/bridge_latency``
histogram of the gateway node (``sys.argv[1]``, e.g. /bioimp_gateway) as one JSON line."""

from __future__ import annotations

import json
import signal
import sys
from typing import Any

import rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Float64MultiArray


def main() -> int:
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = Node("bioimp_bench_probe")

    def on_histogram(msg: Any) -> None:
        sys.stdout.write(json.dumps({"histogram": [int(c) for c in msg.data]}) + "\n")
        sys.stdout.flush()

    node.create_subscription(Float64MultiArray, f"{sys.argv[1]}/bridge_latency", on_histogram, 10)
    stop = [False]
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__(0, True))
    while not stop[0]:
        rclpy.spin_once(node, timeout_sec=0.2)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
