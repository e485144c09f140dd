"""Zenoh across machines: the example mutual-TLS + ACL router (deploy/tls-acl) lets in only who it should.

A real ``bioimp router --zenoh-config`` runs the example config with freshly generated test
certificates (in the test's tmp dir). Sessions present one certificate each; the ACL matches
their common name. Only ``supervisor`` may query gains/limits, only ``controller`` may publish
joint commands; a node with another common name, no certificate or a foreign CA gets nothing.
"""

from __future__ import annotations

import importlib.util
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType

import pytest
import zenoh

from bioimp.bus import CONTROL, Publisher, RejectCounter, open_session, query, serve, subscribe
from bioimp.settings import ServiceSettings
from schemas import keys
from schemas.messages import Ack, EStop, Gains, JointCommand, SafetyLimits
from schemas.presets import preset
from tests.support import REPO, Proc, on_free_port, wait_until

DEPLOY = REPO / "deploy" / "tls-acl"
ROBOT = "baxter-left"
EXAMPLE_CERT_DIR = "/etc/bioimp/tls"


def load_make_certs() -> ModuleType:
    spec = importlib.util.spec_from_file_location("make_certs", DEPLOY / "make_certs.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def render(example: str, out: Path, cert_dir: Path, identity: str | None = None) -> Path:
    """The example config with its certificate paths pointing at the test's certificates."""
    text = (DEPLOY / example).read_text().replace(EXAMPLE_CERT_DIR, str(cert_dir))
    if identity is not None:
        text = text.replace("/controller.", f"/{identity}.")
    out.write_text(text)
    return out


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    make_certs = load_make_certs()
    root = tmp_path_factory.mktemp("tls")
    ours = root / "ours"
    make_certs.make_certs(
        ours, [*make_certs.SERVICE_IDENTITIES, "intruder"], hosts=["localhost"], ips=["127.0.0.1"]
    )
    # Same common name as the real supervisor, signed by a CA the router does not trust.
    foreign = root / "foreign"
    make_certs.make_certs(foreign, ["supervisor"])
    return {"ours": ours, "foreign": foreign, "root": root}


@pytest.fixture(scope="module")
def tls_router(pki: dict[str, Path]) -> Iterator[str]:
    """One router for the module: its ACL is stateless, each test opens its own sessions."""
    config = render("router.json5", pki["root"] / "router.json5", pki["ours"])
    started: list[Proc] = []

    def start(port: int) -> str:
        endpoint = f"tls/127.0.0.1:{port}"
        args = ["router", "--zenoh-config", str(config), "--listen", endpoint]
        started.append(Proc(args, pki["root"], "tls-router"))
        started[-1].wait_output("router ready")
        return endpoint

    try:
        yield on_free_port(start)
    finally:
        for proc in started:
            proc.stop()


@pytest.fixture
def identity_session(
    tls_router: str, pki: dict[str, Path], tmp_path: Path
) -> Iterator[Callable[..., zenoh.Session]]:
    opened: list[zenoh.Session] = []

    def open_as(identity: str, cert_dir: Path | None = None) -> zenoh.Session:
        config = render(
            "service.json5", tmp_path / f"{identity}.json5", cert_dir or pki["ours"], identity
        )
        settings = ServiceSettings(connect=[tls_router], zenoh_config=config)
        session = open_session(settings, wait_s=3)
        opened.append(session)
        return session

    yield open_as
    for session in opened:
        session.close()


def test_example_configs_are_valid_zenoh_configs(pki: dict[str, Path], tmp_path: Path) -> None:
    for example in ("router.json5", "service.json5"):
        config = zenoh.Config.from_file(str(render(example, tmp_path / example, pki["ours"])))
        assert config.get_json("transport/link/tls/enable_mtls") == "true", example
    router = zenoh.Config.from_file(str(render("router.json5", tmp_path / "r.json5", pki["ours"])))
    assert router.get_json("access_control/enabled") == "true"
    assert router.get_json("access_control/default_permission") == '"deny"'


def test_private_keys_are_written_private(pki: dict[str, Path]) -> None:
    modes = {p.name: p.stat().st_mode & 0o777 for p in pki["ours"].glob("*.key")}
    assert modes and all(mode == 0o600 for mode in modes.values()), f"key file modes: {modes}"
    assert not (pki["ours"] / "ca.key").exists(), "the CA key is kept only on request"


def gains_server(session: zenoh.Session) -> tuple[list[Gains], Callable[[], None]]:
    applied: list[Gains] = []

    def on_set(gains: Gains) -> Ack:
        applied.append(gains)
        return Ack(side="controller", revision=len(applied))

    stop = serve(
        session,
        keys.gains(ROBOT),
        Gains,
        lambda: preset("sawing"),
        on_set,
        RejectCounter("gains"),
        side="controller",
    )
    return applied, stop


def test_only_the_supervisor_can_set_gains(identity_session: Callable[..., zenoh.Session]) -> None:
    controller = identity_session("controller")
    applied, stop_serving = gains_server(controller)
    try:
        proposal = preset("sawing").model_copy(update={"a": 0.01})
        for intruder in ("intruder", "robot", "recorder"):
            replies = query(identity_session(intruder), keys.gains(ROBOT), Ack, proposal, 0.5)
            assert replies == [], f"{intruder} got {len(replies)} replies to a gains set"
        # The queryable serves queries in order: had any refused set reached it, it would have
        # been applied before this one.
        supervisor = identity_session("supervisor")
        replies = wait_until(
            lambda: query(supervisor, keys.gains(ROBOT), Ack, proposal, 1.0),
            10,
            "the supervisor's gains set to be acknowledged",
        )
        assert replies[0].value == Ack(side="controller", revision=1), replies
        assert len(applied) == 1, f"{len(applied)} gains sets reached the controller, expected 1"
        current = query(supervisor, keys.gains(ROBOT), Gains, None, 1.0)
        assert current and current[0].value is not None, f"supervisor get failed: {current}"
    finally:
        stop_serving()


def test_only_the_supervisor_can_set_limits(identity_session: Callable[..., zenoh.Session]) -> None:
    robot = identity_session("robot")
    applied: list[SafetyLimits] = []
    stop_serving = serve(
        robot,
        keys.limits(ROBOT),
        SafetyLimits,
        lambda: SafetyLimits(),
        lambda limits: (applied.append(limits), Ack(side="robot", revision=limits.revision))[1],
        RejectCounter("limits"),
        side="robot",
    )
    try:
        proposal = SafetyLimits(revision=7, command_timeout_s=0.5)
        for intruder in ("intruder", "controller"):
            replies = query(identity_session(intruder), keys.limits(ROBOT), Ack, proposal, 0.5)
            assert replies == [], f"{intruder} got {len(replies)} replies to a limits set"
        supervisor = identity_session("supervisor")
        replies = wait_until(
            lambda: query(supervisor, keys.limits(ROBOT), Ack, proposal, 1.0),
            10,
            "the supervisor's limits set to be acknowledged",
        )
        assert replies[0].value == Ack(side="robot", revision=7), replies
        assert len(applied) == 1, f"{len(applied)} limits sets reached the robot, expected 1"
    finally:
        stop_serving()


def test_only_the_controller_can_publish_joint_commands(
    identity_session: Callable[..., zenoh.Session],
) -> None:
    received: list[JointCommand] = []
    subscriber = subscribe(
        identity_session("robot"),
        keys.joint_command(ROBOT),
        JointCommand,
        lambda command, _sample: received.append(command),
        RejectCounter("command"),
    )
    # A recorder subscribes too: it receives commands though it may not send them.
    recorded: list[JointCommand] = []
    recorder_sub = subscribe(
        identity_session("recorder"),
        keys.joint_command(ROBOT),
        JointCommand,
        lambda command, _sample: recorded.append(command),
        RejectCounter("recorder"),
    )
    publishers = {
        name: Publisher(identity_session(name), keys.joint_command(ROBOT), JointCommand, CONTROL)
        for name in ("intruder", "robot", "supervisor", "controller")
    }
    marker = {"intruder": 11.0, "robot": 12.0, "supervisor": 13.0, "controller": 1.0}
    rounds = 50
    try:
        # Interleaved, so every refused put was sent before the controller's last one.
        for i in range(rounds):
            for name, publisher in publishers.items():
                publisher.put(
                    JointCommand(
                        seq=publisher.next_seq(),
                        stamp_ns=time.time_ns(),
                        state_seq=i,
                        effort=[marker[name]] * 7,
                    )
                )
        wait_until(
            lambda: (
                sum(c.effort[0] == 1.0 for c in received) >= rounds * 0.9
                and len(recorded) >= rounds * 0.9
            ),
            10,
            "the controller's commands to reach the robot side and the recorder",
        )
        senders = sorted({c.effort[0] for c in received} - {1.0})
        assert senders == [], f"commands from unauthorised sessions arrived (markers {senders})"
        from_controller = sum(c.effort[0] == 1.0 for c in received)
        assert from_controller <= rounds
    finally:
        subscriber.undeclare()
        recorder_sub.undeclare()


def test_any_service_identity_can_engage_the_estop(
    identity_session: Callable[..., zenoh.Session],
) -> None:
    engaged: list[EStop] = []
    subscribe(
        identity_session("robot"),
        keys.estop(ROBOT),
        EStop,
        lambda estop, _sample: engaged.append(estop),
        RejectCounter("estop"),
    )
    publisher = Publisher(identity_session("recorder"), keys.estop(ROBOT), EStop, CONTROL)

    def send() -> bool:
        publisher.put(EStop(seq=publisher.next_seq(), stamp_ns=time.time_ns(), engaged=True))
        return bool(engaged)

    wait_until(send, 10, "an e-stop from the recorder's identity to reach the robot side")


@pytest.mark.parametrize("how", ["no certificate", "foreign CA"])
def test_sessions_without_a_trusted_certificate_cannot_connect(
    tls_router: str, pki: dict[str, Path], tmp_path: Path, how: str
) -> None:
    config = render("service.json5", tmp_path / "c.json5", pki["foreign"], "supervisor")
    if how == "no certificate":
        text = config.read_text()
        text = text.replace(str(pki["foreign"]) + "/ca.pem", str(pki["ours"]) + "/ca.pem")
        text = "\n".join(
            line for line in text.splitlines() if "connect_" not in line and "mtls" not in line
        )
        config.write_text(text)
    else:
        # Trust the router (our CA) but present a supervisor certificate from another CA.
        config.write_text(
            config.read_text().replace(
                str(pki["foreign"]) + "/ca.pem", str(pki["ours"]) + "/ca.pem"
            )
        )
    settings = ServiceSettings(connect=[tls_router], zenoh_config=config)
    with pytest.raises(ConnectionError):
        open_session(settings, wait_s=0.5).close()
    # The same endpoint with a trusted supervisor certificate connects: the refusal above is
    # the certificate's, not the router's or the endpoint's.
    trusted = render("service.json5", tmp_path / "ok.json5", pki["ours"], "supervisor")
    open_session(ServiceSettings(connect=[tls_router], zenoh_config=trusted), wait_s=3).close()
