"""Baxter's ROS 1 interface for one or both arms, used the way baxter_interface uses it (SDK
1.2.0).

The only module of the gateway that imports rospy (besides the emulator). Callbacks run on
rospy's threads; publishing is thread-safe.
"""

from __future__ import annotations

import http.client
import logging
import os
import threading
import xmlrpc.client
from collections.abc import Callable, Sequence
from typing import Any

import rospy
from sensor_msgs.msg import JointState as RosJointState
from std_msgs.msg import Bool, Empty, Float64

from services.baxter_gateway.baxter_msgs import AssemblyState, JointCommand

log = logging.getLogger("bioimp.gateway.ros")


class _TimeoutTransport(xmlrpc.client.Transport):
    """XML-RPC over HTTP with a socket timeout (the default waits forever)."""

    def __init__(self, timeout_s: float) -> None:
        super().__init__()
        self._timeout_s = timeout_s

    def make_connection(self, host: Any) -> http.client.HTTPConnection:
        connection = super().make_connection(host)
        connection.timeout = self._timeout_s
        return connection


def master_reachable(uri: str, timeout_s: float = 0.5) -> bool:
    """Whether the ROS master at ``uri`` answers getPid (one XML-RPC round trip)."""
    try:
        proxy = xmlrpc.client.ServerProxy(uri, transport=_TimeoutTransport(timeout_s))
        reply: Any = proxy.getPid("/bioimp_probe")
        return bool(reply[0] == 1)
    except (OSError, xmlrpc.client.Error):
        return False


def wait_for_master(uri: str, stop: threading.Event) -> bool:
    """Block until the master answers (logging once) or ``stop`` is set; True if it answered."""
    warned = False
    while not stop.is_set():
        if master_reachable(uri):
            return True
        if not warned:
            log.warning("waiting for the ROS master at %s (is Baxter on, ROS_IP set?)", uri)
            warned = True
        stop.wait(0.2)
    return False


def init_node(name: str) -> None:
    """rospy.init_node, leaving signals to us and our log lines on stderr.

    Wall time, as on the robot (no /use_sim_time). rospy reconfigures Python logging to its
    own files under ROS_LOG_DIR, dropping the root handlers: put ours back next to its own.
    """
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    rospy.init_node(name, disable_signals=True, disable_rostime=True)
    for handler in handlers:
        if handler not in root.handlers:
            root.addHandler(handler)
    root.setLevel(level)


class LimbLink:
    """One arm's topics, /robot/limb/<side>/..., as baxter_interface's Limb declares them."""

    def __init__(self, side: str) -> None:
        limb = f"/robot/limb/{side}"
        self.command = rospy.Publisher(
            f"{limb}/joint_command", JointCommand, queue_size=1, tcp_nodelay=True
        )
        self.command_timeout = rospy.Publisher(
            f"{limb}/joint_command_timeout", Float64, queue_size=10, latch=True
        )
        self.gravity_off = rospy.Publisher(
            f"{limb}/suppress_gravity_compensation", Empty, queue_size=1, tcp_nodelay=True
        )
        self.cuff_off = rospy.Publisher(
            f"{limb}/suppress_cuff_interaction", Empty, queue_size=1, tcp_nodelay=True
        )
        self._empty = Empty()

    def torques(self, names: Sequence[str], efforts: Sequence[float]) -> None:
        self.command.publish(JointCommand(JointCommand.TORQUE_MODE, efforts, names))

    def hold(self, names: Sequence[str], positions: Sequence[float]) -> None:
        """Position mode at ``positions``: Baxter leaves torque mode and holds there."""
        self.command.publish(JointCommand(JointCommand.POSITION_MODE, positions, names))

    def set_command_timeout(self, seconds: float) -> None:
        self.command_timeout.publish(Float64(seconds))

    def suppress_gravity_compensation(self) -> None:
        self.gravity_off.publish(self._empty)

    def suppress_cuff_interaction(self) -> None:
        self.cuff_off.publish(self._empty)


class BaxterLink:
    """The robot's topics (/robot/joint_states, /robot/state, enable, stop, reset), once per
    process, and each served arm's own (``limbs``), as Baxter's SDK declares them."""

    def __init__(
        self,
        sides: Sequence[str],
        master_uri: str,
        node_name: str,
        on_joint_state: Callable[[Any], None],
        on_robot_state: Callable[[AssemblyState], None],
    ) -> None:
        os.environ["ROS_MASTER_URI"] = master_uri
        init_node(node_name)
        self.limbs = {side: LimbLink(side) for side in sides}
        self.enable = rospy.Publisher("/robot/set_super_enable", Bool, queue_size=10)
        self.reset = rospy.Publisher("/robot/set_super_reset", Empty, queue_size=10)
        self.stop = rospy.Publisher("/robot/set_super_stop", Empty, queue_size=10)
        self._subscribers = [
            rospy.Subscriber(
                "/robot/joint_states",
                RosJointState,
                on_joint_state,
                queue_size=1,
                tcp_nodelay=True,
            ),
            rospy.Subscriber("/robot/state", AssemblyState, on_robot_state, queue_size=1),
        ]
        self._empty = Empty()

    def set_enabled(self, enabled: bool) -> None:
        self.enable.publish(Bool(enabled))

    def super_reset(self) -> None:
        self.reset.publish(self._empty)

    def super_stop(self) -> None:
        self.stop.publish(self._empty)

    def shutdown(self) -> None:
        # Unregisters every topic with the master and closes the connections.
        rospy.signal_shutdown("bioimp gateway stopping")
