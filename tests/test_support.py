"""The test harness itself: a port lost to another process is picked again, and stopping a
process stops what it left in its process group."""

from __future__ import annotations

import socket
from collections.abc import Callable

import pytest

from tests.support import PortTaken, Proc, gone, on_free_port, wait_until


def test_a_router_whose_port_was_taken_starts_again_on_another(
    procs: Callable[..., Proc],
) -> None:
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        taken = holder.getsockname()[1]
        tried: list[int] = []

        def start(port: int) -> int:
            port = port if tried else taken  # the first attempt loses the race for sure
            tried.append(port)
            router = procs("router", "--listen", f"tcp/127.0.0.1:{port}", name=f"router-{port}")
            router.wait_output("router ready", 60)
            return port

        port = on_free_port(start)

    assert tried == [taken, port] and port != taken


def test_a_child_failing_for_another_reason_is_not_started_again(
    procs: Callable[..., Proc],
) -> None:
    tried: list[int] = []

    def start(port: int) -> None:
        tried.append(port)
        procs("router", "--listen", f"tcp/127.0.0.1:{port}", "--log-level", "loud").wait_output(
            "router ready", 60
        )

    with pytest.raises(AssertionError, match="exited early") as failed:
        on_free_port(start)
    assert not isinstance(failed.value, PortTaken) and len(tried) == 1


def test_stop_kills_what_the_process_left_in_its_group(procs: Callable[..., Proc]) -> None:
    # sh leaves a grandchild that ignores SIGTERM in the group, then becomes a server that
    # SIGTERM ends: only the SIGKILL to the group after it ends the grandchild.
    left = '(trap "" TERM; exec sleep 600) & echo "grandchild $!"; exec "$@"'
    server = procs(
        "0", "--bind", "127.0.0.1", module="http.server", prefix=("sh", "-c", left, "sh")
    )
    server.wait_output("Serving HTTP", 60)
    grandchild = int(server.output.split("grandchild ")[1].split()[0])
    assert not gone(grandchild)

    server.stop()

    wait_until(lambda: gone(grandchild), 10, "the grandchild gone with its group")
