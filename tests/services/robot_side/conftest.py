"""The gateway's ROS fixtures (a ROS-capable interpreter, a real rosmaster) for the shell tests."""

from tests.services.baxter_gateway.conftest import ros_master, ros_python

__all__ = ["ros_master", "ros_python"]
