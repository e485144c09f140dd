"""Multi-host for real, secured as compose runs it, under attack: router, sim, controller
and supervisor each on a "host" of its own, an operator on a fifth and an intruder on a sixth.

Each host is a Linux network namespace with one veth interface on a private bridge; the
subnet (10.250.X.0/24) is made by the test and removed afterwards, even on failure. The
bridge has no address, so the traffic stays between the test's namespaces. The certificates
come from compose's own `certs` command (with the router's address added to its names); the
router runs compose's router config (mutual TLS + the ACL) and log level; the services run
compose's command lines with only the router endpoint and the certificate directory changed.
The intruder tries, without a certificate and with each of two other services' (stolen)
certificates, to publish commands and states, set gains and limits, and reset the e-stop.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from bioimp.cli import build_parser
from bioimp.ops.secure import ACL_TRACE_RUST_LOG, CONFIG, ROUTER
from tests.deploy.composefile import (
    TLS_DIR,
    bioimp_argv,
    healthcheck_argv,
    load,
    with_router,
    with_tls_dir,
)
from tests.support import REPO, Proc

HOSTS = ("router", "sim", "controller", "supervisor", "operator", "intruder")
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


def start_in(net: Network, host: str, *argv: str, stdin: bool = False) -> subprocess.Popen[str]:
    """A short-lived process on ``host`` whose output the test reads."""
    return subprocess.Popen(
        [*net.exec_prefix(host), sys.executable, "-m", *argv],
        stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO,
    )


def compose_certs(out: Path, router_ip: str) -> None:
    """compose's certs command, into ``out`` instead of the volumes: the router's certificate
    also names its address here, and each config names the directory it is in (no mounts)."""
    argv = list(load({"BIOIMP_API_TOKEN": TOKEN})["services"]["certs"]["command"])
    argv[argv.index("--out") + 1] = str(out)
    del argv[argv.index("--mounted-at") : argv.index("--mounted-at") + 2]
    del argv[argv.index("--owner") : argv.index("--owner") + 2]  # the test runs them as root
    args = build_parser().parse_args([*argv, "--ip", router_ip])
    assert args._run(args) == 0


def attack(net: Network, endpoint: str, config: str, mode: str) -> dict[str, object]:
    attacker = start_in(net, "intruder", "tests.deploy.attack", endpoint, config, ROBOT, mode)
    out, err = attacker.communicate(timeout=300)
    assert attacker.returncode == 0, err
    return dict(json.loads(out.splitlines()[-1]))


def next_step(probe: subprocess.Popen[str], name: str) -> dict[str, object]:
    assert probe.stdout is not None
    line = probe.stdout.readline()
    step = json.loads(line) if line.startswith("{") else {}
    if step.get("step") != name:
        out, err = probe.communicate(timeout=30)
        raise AssertionError(f"probe: expected {name}, got {line!r}\n{out}{err}")
    return dict(step)


def go(probe: subprocess.Popen[str]) -> None:
    assert probe.stdin is not None
    probe.stdin.write("go\n")
    probe.stdin.flush()


def without_certificate(config: Path, out: Path) -> str:
    """A client config that trusts the deployment's CA (its certificate is no secret) but has
    no certificate of its own."""
    document = json.loads(config.read_text())
    for field in ("connect_certificate", "connect_private_key", "enable_mtls"):
        del document["transport"]["link"]["tls"][field]
    out.write_text(json.dumps(document))
    return str(out)


NOTHING = {"acked": 0, "refused": 0}
"""What an attempt the router refuses gets back: no reply at all, not even a refusal."""


def test_a_secured_session_across_hosts_only_changes_endpoints_and_withstands_intruders(
    testnet: Network, procs: Callable[..., Proc], tmp_path: Path
) -> None:
    router = f"tls/{testnet.hosts['router']}:7447"
    compose = load({"BIOIMP_API_TOKEN": TOKEN})["services"]
    tls = tmp_path / "tls"
    compose_certs(tls, testnet.hosts["router"])

    # The router: compose's router config and log level, on its host address, plus the ACL's
    # trace, the only level at which zenoh logs each refused message.
    router_config = compose["router"]["command"][1].replace(TLS_DIR, str(tls / ROUTER))
    log_level = compose["router"]["environment"]["RUST_LOG"]
    assert ACL_TRACE_RUST_LOG.startswith(log_level + ",")
    router_proc = procs(
        "router", "--zenoh-config", router_config, "--listen", router, name="router",
        env={"RUST_LOG": ACL_TRACE_RUST_LOG}, prefix=testnet.exec_prefix("router"),
    )  # fmt: skip
    router_proc.wait_output("router ready", timeout=120)

    # The services: compose.yaml's command lines and environment, with the router's address
    # instead of its container name, the directory of their certificates instead of their
    # volume, and a local directory for the supervisor's state.
    identity = {"controller": "controller", "sim": "robot", "supervisor": "supervisor"}
    for host, name in identity.items():
        argv = with_tls_dir(with_router(bioimp_argv(compose[host]), router), tls / name)
        if host == "supervisor":
            argv[argv.index("--state-dir") + 1] = str(tmp_path / "supervisor-state")
        procs(*argv, name=host, env=compose[host]["environment"],
              prefix=testnet.exec_prefix(host))  # fmt: skip

    # The operator reads with the recorder's (read-only) certificate and drives the API.
    beta = [4.0, 2.5, 0.6, 0.2, 0.2, 0.24, 0.75]
    api = f"http://{testnet.hosts['supervisor']}:8000"
    reader = str(tls / "recorder" / CONFIG)
    operator = start_in(
        testnet, "operator", "tests.deploy.probe", router, reader, ROBOT, api, TOKEN,
        json.dumps({"beta": beta}), stdin=True,
    )  # fmt: skip
    try:
        loop = next_step(operator, "loop")
        assert int(str(loop["commands"])) > 0

        # compose.yaml's healthchecks pass on each host (run side by side: each costs seconds).
        checks = {
            host: start_in(
                testnet,
                host,
                "bioimp.cli",
                *with_tls_dir(with_router(healthcheck_argv(compose[host]), router), tls / name),
            )  # fmt: skip
            for host, name in identity.items()
        }
        for host, check in checks.items():
            output, errors = check.communicate(timeout=180)
            assert check.returncode == 0, f"{host} healthcheck: {output}{errors}"

        # The attack while the loop runs: no certificate, then the recorder's and the
        # robot side's certificates (the robot's may publish states: it owns them).
        stolen = {name: str(tls / name / CONFIG) for name in ("recorder", "robot")}
        no_cert = without_certificate(tls / "recorder" / CONFIG, tmp_path / "no-cert.json5")
        results = {
            "no certificate": attack(testnet, router, no_cert, "stream"),
            "recorder": attack(testnet, router, stolen["recorder"], "stream"),
            "robot": attack(testnet, router, stolen["robot"], "commands"),
        }
        assert results["no certificate"]["connected"] is False, results
        for name in stolen:
            assert results[name]["connected"] is True, results
            assert results[name]["gains"] == NOTHING, results
            assert results[name]["limits"] == NOTHING, results
        go(operator)
        attacked = next_step(operator, "attacked")
        forged = attacked["forged_seen"]
        assert isinstance(forged, dict)
        assert forged == {"commands": 0, "states": 0}, attacked
        assert int(str(attacked["commands_after"])) > int(str(attacked["commands_before"]))
        assert "torque" in attacked["robot_modes"], attacked
        gains = attacked["gains"]
        assert isinstance(gains, dict) and gains["a"] != 0.5, gains

        # The e-stop engaged over HTTP; nobody but the supervisor can release it.
        next_step(operator, "engaged")
        resets = {"no certificate": attack(testnet, router, no_cert, "reset")}
        resets |= {
            name: attack(testnet, router, config, "reset") for name, config in stolen.items()
        }
        assert resets["no certificate"]["connected"] is False, resets
        for name in stolen:
            assert resets[name]["estop_reset"] == NOTHING, resets
            # A set with engaged=false on estop is let through (anyone may engage there)
            # and refused by each side that serves it: controller, robot side, supervisor.
            assert resets[name]["estop_set_release"] == {"acked": 0, "refused": 3}, resets
        go(operator)
        still = next_step(operator, "reset_attacked")
        estop = still["estop"]
        assert isinstance(estop, dict) and estop["supervisor"]["engaged"], estop
        assert all(estop["sides"][s]["engaged"] for s in ("controller", "robot")), estop

        # The supervisor resets; the loop closes again and a gain change goes through.
        healed = next_step(operator, "healed")
        assert healed["gains"]["beta"] == beta, healed  # type: ignore[index]
        out, err = operator.communicate(timeout=120)
        assert operator.returncode == 0, err
    finally:
        if operator.poll() is None:
            operator.kill()
            operator.wait(5)

    # The router's log names each refused attempt: the peer without a certificate, and each
    # refused message by the intruder's session.
    log = router_proc.output
    assert "peer sent no certificates" in log
    refused = {
        results["recorder"]["zid"]: ("joint_command", "joint_state", "gains", "limits"),
        results["robot"]["zid"]: ("joint_command", "gains", "limits"),
        resets["recorder"]["zid"]: ("estop/reset",),
        resets["robot"]["zid"]: ("estop/reset",),
    }
    for zid, refused_keys in refused.items():
        for key in refused_keys:
            line = rf"{zid}\b.*unauthorized to [\w/ ]+ \(ingress\) on bioimp/{ROBOT}/{key}\b"
            assert re.search(line, log), f"no refusal of {zid} on {key} in the router's log"
    print(f"\nattacks: {json.dumps(results)}\nresets: {json.dumps(resets)}")
