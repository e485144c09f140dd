"""A ROS 2 test client, run from .venv-ros2 by the tests: a RosLink (the code under test) plus raw
publishers for messages a correct link would never send, driven by JSON lines on stdin and
answering with JSON lines on stdout ({"event": ...}).

Requests ({"op": ...}): ``description``; ``state`` (the newest state and the counters);
``send`` {efforts} once through the link; ``stream`` {efforts, rate_hz} through the link until
``silence``; ``raw_state`` {name, position, velocity, effort} and ``raw_command`` {data}
published as given; ``params`` {node, names} another node's parameters (through its
parameter services, as ``ros2 param get`` does); ``set_params`` {node, params: {name: value}}
set through SetParameters (as ``ros2 param set`` does), one result each;
``subscribe_telemetry`` {node} then ``telemetry``: the newest ``~/impedance`` and
``~/tracking`` messages of that node; ``close`` (the link's shutdown: zero efforts, then leave).
"""

from __future__ import annotations

import json
import os
import sys
import threading

from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from services.ros2_gateway.events import emit
from services.ros2_gateway.ros_link import LinkConfig, RosLink, State, qos, topic


def main() -> int:
    config = LinkConfig(**json.loads(os.environ.get("LINK_CONFIG", "{}")))
    newest: list[State] = []

    def on_state(state: State) -> None:
        newest[:] = [state]

    link = RosLink(config, on_state, node_name="test_client")
    ns = config.namespace
    raw_states = link.node.create_publisher(JointState, topic(ns, "joint_states"), qos())
    raw_commands = link.node.create_publisher(
        Float64MultiArray, topic(ns, f"{config.controller}/commands"), qos("reliable", 1)
    )
    streaming = threading.Event()
    telemetry: dict[str, JointState] = {}
    emit("ready")
    for line in sys.stdin:
        request = json.loads(line)
        op = request["op"]
        if op == "description":
            d = link.wait_description(float(request.get("timeout_s", 60.0)))
            emit(
                "description", robot=d and d.robot, joints=list(link.joints),
                limits=[[j.name, j.lower, j.upper, j.effort_nm] for j in d.joints] if d else [],
            )  # fmt: skip
        elif op == "state":
            s = newest[0] if newest else None
            emit(
                "state", states=link.states, rejects=link.rejects.snapshot(),
                position=s and list(s.position), velocity=s and list(s.velocity),
                effort=s and list(s.effort), stamp_ns=s and s.stamp_ns,
            )  # fmt: skip
        elif op == "send":
            emit("sent", refused=link.send(request["efforts"]), rejects=link.rejects.snapshot())
        elif op == "stream":
            streaming.clear()
            efforts, period_s = request["efforts"], 1.0 / float(request["rate_hz"])

            def stream(efforts: list[float] = efforts, period_s: float = period_s) -> None:
                while not streaming.wait(period_s):
                    link.send(efforts)

            threading.Thread(target=stream, daemon=True).start()
            emit("streaming")
        elif op == "silence":
            streaming.set()
            emit("silent")
        elif op == "raw_state":
            msg = JointState(name=request["name"])
            msg.position, msg.velocity = request["position"], request["velocity"]
            msg.effort = request.get("effort", [])
            raw_states.publish(msg)
            emit("published")
        elif op == "raw_command":
            raw_commands.publish(Float64MultiArray(data=request["data"]))
            emit("published")
        elif op == "params":
            remote = AsyncParameterClient(link.node, request["node"])
            got = threading.Event()
            if remote.wait_for_services(30.0):
                future = remote.get_parameters(request["names"], lambda _f, got=got: got.set())
                got.wait(30.0)  # the link's executor thread spins the node
            values = future.result().values if got.is_set() else []
            emit("params", values=[parameter_value_to_python(v) for v in values])
        elif op == "set_params":  # as `ros2 param set` does: SetParameters, one result each
            remote = AsyncParameterClient(link.node, request["node"])
            got = threading.Event()
            results = []
            if remote.wait_for_services(30.0):
                params = [Parameter(k, value=v) for k, v in request["params"].items()]
                future = remote.set_parameters(params, lambda _f, got=got: got.set())
                if got.wait(60.0):
                    results = [
                        {"successful": r.successful, "reason": r.reason}
                        for r in future.result().results
                    ]
            emit("set", results=results)
        elif op == "subscribe_telemetry":  # the gateway's ~/impedance and ~/tracking
            for name in ("impedance", "tracking"):
                link.node.create_subscription(
                    JointState, f"/{request['node']}/{name}",
                    lambda msg, name=name: telemetry.__setitem__(name, msg), 10,
                )  # fmt: skip
            emit("subscribed")
        elif op == "telemetry":
            emit(
                "telemetry",
                **{
                    name: {"name": list(m.name), "position": list(m.position),
                           "velocity": list(m.velocity), "effort": list(m.effort)}
                    for name, m in telemetry.items()
                },
            )  # fmt: skip
        elif op == "close":
            streaming.set()
            link.close()
            emit("closed")
            return 0
    link.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
