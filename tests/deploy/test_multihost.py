"""Multi-host for real: router, sim, controller and supervisor each on a "host" of its own.

Each host is a Linux network namespace with one veth interface on a private bridge; the
subnet (10.250.X.0/24) is made by the test and removed afterwards, even on failure. The
bridge has no address, so the traffic stays between the test's namespaces. The services run
the command lines of compose.yaml with only the router endpoint changed; an operator's probe
in a fifth namespace checks the loop over Zenoh and changes a gain over HTTP.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.deploy.composefile import bioimp_argv, healthcheck_argv, load, with_router
from tests.support import REPO, Proc

HOSTS = ("router", "sim", "controller", "supervisor", "operator")
PREFIX = f"bimp{os.getpid()}"
TOKEN = "multi-host-test-token-0123456789"
ROBOT = "baxter-left"


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30, check=check)


def namespaces_refused() -> str | None:
    """Why this machine cannot run the test, or None."""
    if shutil.which("ip") is None:
        return "iproute2 (`ip`) is not installed"
    if os.geteuid() != 0:
        return "network namespaces need root"
    probe = f"{PREFIX}-probe"
    result = ip("netns", "add", probe, check=False)
    if result.returncode != 0:
        return f"the kernel refuses network namespaces here: {result.stderr.strip()}"
    ip("netns", "del", probe, check=False)
    return None


pytestmark = pytest.mark.skipif((reason := namespaces_refused()) is not None, reason=reason or "")


@dataclass
class Network:
    subnet: str  # "10.250.X"
    hosts: dict[str, str]  # host -> its address

    def namespace(self, host: str) -> str:
        return f"{PREFIX}-{host}"

    def exec_prefix(self, host: str) -> list[str]:
        return ["ip", "netns", "exec", self.namespace(host)]


def free_subnet() -> str:
    """A 10.250.X.0/24 no interface or route of this machine uses (several runs may overlap)."""
    used = ip("-4", "-o", "addr").stdout + ip("-4", "route").stdout
    for offset in range(250):
        candidate = f"10.250.{(os.getpid() + offset) % 250 + 1}"
        if f"{candidate}." not in used:
            return candidate
    raise RuntimeError("no free 10.250.X.0/24 subnet")


def remove_testnet(prefix: str) -> None:
    for line in ip("netns", "list").stdout.splitlines():
        namespace = line.split()[0] if line.strip() else ""
        if namespace.startswith(f"{prefix}-"):
            for pid in ip("netns", "pids", namespace, check=False).stdout.split():
                with contextlib.suppress(ProcessLookupError):
                    os.kill(int(pid), 9)
            ip("netns", "del", namespace, check=False)
    ip("link", "del", prefix, check=False)  # the bridge; its veth ends went with the namespaces


def remove_stale_testnets() -> None:
    """Leftovers of a test run that was killed before its cleanup (its pid is gone)."""
    for line in ip("netns", "list").stdout.splitlines():
        name = line.split()[0] if line.strip() else ""
        owner = name.removeprefix("bimp").split("-", 1)[0]
        if name.startswith("bimp") and owner.isdigit() and not Path(f"/proc/{owner}").exists():
            remove_testnet(f"bimp{owner}")


@pytest.fixture
def testnet() -> Iterator[Network]:
    remove_stale_testnets()
    subnet = free_subnet()
    net = Network(subnet, {host: f"{subnet}.{i}" for i, host in enumerate(HOSTS, start=1)})
    try:
        ip("link", "add", PREFIX, "type", "bridge")
        ip("link", "set", PREFIX, "up")
        for i, (host, address) in enumerate(net.hosts.items(), start=1):
            namespace, outside, inside = net.namespace(host), f"{PREFIX}v{i}", f"{PREFIX}p{i}"
            ip("netns", "add", namespace)
            ip("link", "add", outside, "type", "veth", "peer", "name", inside)
            ip("link", "set", inside, "netns", namespace)
            ip("link", "set", outside, "master", PREFIX)
            ip("link", "set", outside, "up")
            ip("-n", namespace, "link", "set", inside, "name", "eth0")
            ip("-n", namespace, "addr", "add", f"{address}/24", "dev", "eth0")
            ip("-n", namespace, "link", "set", "eth0", "up")
            ip("-n", namespace, "link", "set", "lo", "up")
        yield net
    finally:
        remove_testnet(PREFIX)


def start_in(net: Network, host: str, *argv: str) -> subprocess.Popen[str]:
    """A short-lived process on ``host`` whose output the test reads."""
    return subprocess.Popen(
        [*net.exec_prefix(host), sys.executable, "-m", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO,
    )


def test_a_sawing_session_across_four_hosts_only_changes_endpoints(
    testnet: Network, procs: Callable[..., Proc], tmp_path: Path
) -> None:
    router = f"tcp/{testnet.hosts['router']}:7447"
    compose = load({"BIOIMP_API_TOKEN": TOKEN})["services"]

    # The router: the configuration compose mounts into zenohd, listening on its host address.
    procs(
        "router", "--zenoh-config", str(REPO / "deploy/router.json5"), "--listen", router,
        name="router", prefix=testnet.exec_prefix("router"),
    ).wait_output("router ready", timeout=120)  # fmt: skip

    # The services: compose.yaml's command lines and environment, with the router's address
    # instead of its container name and a local directory for the supervisor's volume.
    for host in ("controller", "sim", "supervisor"):
        argv = with_router(bioimp_argv(compose[host]), router)
        if host == "supervisor":
            argv[argv.index("--state-dir") + 1] = str(tmp_path / "supervisor-state")
        procs(*argv, name=host, env=compose[host]["environment"],
              prefix=testnet.exec_prefix(host))  # fmt: skip

    # The operator: waits for the loop to close, changes a gain over HTTP on the supervisor's
    # host, and asks the controller on its own host for its gains over Zenoh.
    beta = [4.0, 2.5, 0.6, 0.2, 0.2, 0.24, 0.75]
    url = f"http://{testnet.hosts['supervisor']}:8000/api/v1/robots/{ROBOT}/gains"
    patch = json.dumps({"beta": beta})
    operator = start_in(testnet, "operator", "tests.deploy.probe", router, ROBOT, url, TOKEN, patch)
    try:
        assert operator.stdout is not None
        loop = json.loads(operator.stdout.readline() or "{}")
        assert loop.get("step") == "loop", operator.communicate(timeout=10)
        assert loop["controller"]["commands"] > 0 and loop["controller"]["lifecycle"] == "active"
        assert loop["robot"]["mode"] == "torque"

        # compose.yaml's healthchecks pass on each host (run side by side: each costs seconds).
        checks = {
            host: start_in(
                testnet, host, "bioimp.cli", *with_router(healthcheck_argv(compose[host]), router)
            )
            for host in ("controller", "sim", "supervisor")
        }
        for host, check in checks.items():
            output, errors = check.communicate(timeout=180)
            assert check.returncode == 0, f"{host} healthcheck: {output}{errors}"

        out, err = operator.communicate(timeout=300)
        assert operator.returncode == 0, err
        steps = {step["step"]: step for step in map(json.loads, out.splitlines())}
        assert steps["gains"]["beta"] == beta
        assert steps["gains"]["revision"] == steps["patch"]["revision"]
    finally:
        if operator.poll() is None:
            operator.kill()
            operator.wait(5)
