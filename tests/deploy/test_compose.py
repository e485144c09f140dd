"""compose.yaml and the Dockerfile, checked without a Docker engine (none runs here).

The compose file is validated by a real Compose Specification validator (check-jsonschema's
vendored compose-spec schema); every command line it runs is parsed by the real ``bioimp``
CLI, from a wheel built out of exactly the files the Dockerfile copies. The multi-host test
(test_multihost.py) then runs these same command lines across network namespaces.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from bioimp.cli import build_parser
from bioimp.ops.secure import CONFIG, ROUTER, ROUTER_RUST_LOG
from tests.deploy.composefile import (
    COMPOSE,
    PLAIN,
    PLAIN_ROUTER_BY_NAME,
    ROUTER_BY_NAME,
    TLS_DIR,
    MissingVariable,
    active_services,
    bioimp_argv,
    dockerfile_instructions,
    dotenv,
    healthcheck_argv,
    load,
)
from tests.support import REPO

TOKEN = "a-test-token-of-sufficient-length"
ENV = {"BIOIMP_API_TOKEN": TOKEN}
BIOIMP_SERVICES = {
    "sim": "robot",
    "gateway": "robot",
    "controller": "controller",
    "gateway-controller": "controller",
    "ros2-gateway": "robot",
    "ros2-controller": "controller",
    "supervisor": "supervisor",
    "recorder": "recorder",
}
"""Compose service -> the liveliness name its healthcheck must ask for: also its identity
(the common name of the certificate it mounts)."""
ROS_ONLY = {"ros2-emulator", "ros2-watchdog"}
"""The emulated ros2_control arm: ROS processes, not on the Zenoh bus (no certificate)."""
ZENOH_CONFIG = f"{TLS_DIR}/{CONFIG}"


def check_jsonschema(path: Path) -> subprocess.CompletedProcess[str]:
    executable = Path(sys.executable).with_name("check-jsonschema")
    return subprocess.run(
        [str(executable), "--builtin-schema", "vendor.compose-spec", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_compose_file_is_valid_under_the_compose_specification(tmp_path: Path) -> None:
    result = check_jsonschema(COMPOSE)
    assert result.returncode == 0, result.stdout + result.stderr

    # The validator really validates: a misspelt healthcheck key is refused.
    broken = tmp_path / "compose.yaml"
    broken.write_text(COMPOSE.read_text().replace("start_interval:", "start_intervall:"))
    result = check_jsonschema(broken)
    assert result.returncode != 0
    assert "start_intervall" in result.stdout + result.stderr


def test_router_is_the_official_image_pinned_to_the_zenoh_version_of_the_services() -> None:
    router = load(ENV)["services"]["router"]
    match = re.fullmatch(r"eclipse/zenoh:(\d+\.\d+\.\d+)", router["image"])
    assert match, f"router image must be pinned to a release: {router['image']}"
    args = dict(i for i in dockerfile_instructions() if i[0] == "ARG")["ARG"]
    assert args == f"ZENOH_VERSION={match.group(1)}", "Dockerfile installs another zenoh"
    assert importlib.metadata.version("eclipse-zenoh") == match.group(1), (
        "the tests run another zenoh-python than the image and its router"
    )
    assert router["volumes"] == [f"tls-router:{TLS_DIR}:ro"]
    assert router["command"][:2] == ["-c", ZENOH_CONFIG]
    assert router["healthcheck"]["test"][0] == "CMD"
    assert router["environment"]["RUST_LOG"] == ROUTER_RUST_LOG, "refused peers must be logged"
    assert router["depends_on"] == {"certs": {"condition": "service_completed_successfully"}}


def test_every_bioimp_service_connects_to_the_router_by_name_and_is_supervised() -> None:
    services = load(ENV)["services"]
    assert set(services) == {"certs", "router", *BIOIMP_SERVICES, *ROS_ONLY}
    for name in ROS_ONLY:
        assert services[name]["profiles"] == ["ros2-emulator"] and "volumes" not in services[name]
    for name, health_name in BIOIMP_SERVICES.items():
        service = services[name]
        argv = bioimp_argv(service)
        assert argv[argv.index("--connect") + 1] == ROUTER_BY_NAME, name
        assert argv[argv.index("--zenoh-config") + 1] == ZENOH_CONFIG, name
        assert service["image"].startswith(("bioimp:", "bioimp-ros2:")), name
        assert service["restart"] == "unless-stopped", name
        assert service["depends_on"]["router"] == {"condition": "service_healthy"}, name
        check = healthcheck_argv(service)
        assert check[:2] == ["health", health_name], name
        assert check[check.index("--connect") + 1] == ROUTER_BY_NAME, name
        assert check[check.index("--zenoh-config") + 1] == ZENOH_CONFIG, name
    for robot_side, controller in (
        ("sim", "controller"), ("gateway", "gateway-controller"), ("ros2-gateway", "ros2-controller")
    ):  # fmt: skip
        # The robot side is the last up, and so the first down.
        assert services[robot_side]["depends_on"][controller] == {"condition": "service_healthy"}


def test_each_service_mounts_only_its_own_certificate_volume() -> None:
    document = load(ENV)
    for name, identity in BIOIMP_SERVICES.items():
        mounts = [v for v in document["services"][name]["volumes"] if v.startswith("tls-")]
        assert mounts == [f"tls-{identity}:{TLS_DIR}:ro"], name
    certs = document["services"]["certs"]
    assert certs["restart"] == "no" and certs["user"] == "0:0"
    identities = set(BIOIMP_SERVICES.values())
    assert certs["volumes"] == [
        f"tls-{name}:/tls/{name}"
        for name in (ROUTER, "controller", "robot", "supervisor", "recorder")
    ]
    argv = certs["command"]
    assert {argv[i + 1] for i, w in enumerate(argv) if w == "--identity"} == identities
    assert argv[argv.index("--mounted-at") + 1] == TLS_DIR
    assert "router" in {argv[i + 1] for i, w in enumerate(argv) if w == "--host"}
    assert "--if-missing" in argv  # a second `up` keeps the certificates the router has


def test_the_certs_service_writes_what_each_service_mounts(tmp_path: Path) -> None:
    """compose's certs command run for real (into a local directory): each volume holds the
    CA, its own certificate and key and a config naming them at the mount path; a second run
    keeps them."""
    argv = list(load(ENV)["services"]["certs"]["command"])
    argv[argv.index("--out") + 1] = str(tmp_path)
    if os.geteuid() != 0:  # chown to the image's user needs root, as in the container
        del argv[argv.index("--owner") : argv.index("--owner") + 2]
    args = build_parser().parse_args(argv)
    assert args._run(args) == 0
    for name in (ROUTER, *set(BIOIMP_SERVICES.values())):
        files = {p.name: p for p in (tmp_path / name).iterdir()}
        assert set(files) == {"ca.pem", "cert.pem", "key.pem", CONFIG}, name
        assert files["key.pem"].stat().st_mode & 0o777 == 0o600, name
        text = files[CONFIG].read_text()
        assert f"{TLS_DIR}/key.pem" in text and str(tmp_path) not in text, name
    assert "access_control" in (tmp_path / ROUTER / CONFIG).read_text()
    assert not (tmp_path / "operator").exists(), "no certificate nobody mounts"
    before = (tmp_path / "controller" / "key.pem").read_bytes()
    assert args._run(args) == 0
    assert (tmp_path / "controller" / "key.pem").read_bytes() == before


def test_secure_by_default_and_plain_only_by_an_explicit_override() -> None:
    text = COMPOSE.read_text()
    assert "tcp/" not in text, "compose.yaml alone must never put the bus on plain TCP"
    result = check_jsonschema(PLAIN)
    assert result.returncode == 0, result.stdout + result.stderr
    secure, plain = load(ENV)["services"], load(ENV, PLAIN)["services"]

    def as_plain(argv: list[str]) -> list[str]:
        i = argv.index("--zenoh-config")
        stripped = argv[:i] + argv[i + 2 :]
        return [PLAIN_ROUTER_BY_NAME if w == ROUTER_BY_NAME else w for w in stripped]

    for name in BIOIMP_SERVICES:
        assert bioimp_argv(plain[name]) == as_plain(bioimp_argv(secure[name])), name
        assert healthcheck_argv(plain[name]) == as_plain(healthcheck_argv(secure[name])), name
        assert {k: v for k, v in plain[name].items() if k not in ("command", "healthcheck")} == {
            k: v for k, v in secure[name].items() if k not in ("command", "healthcheck")
        }, name
    assert plain["router"]["command"][:2] == ["-c", "/etc/zenoh/router.json5"]
    assert "./deploy/router.json5:/etc/zenoh/router.json5:ro" in plain["router"]["volumes"]


def test_the_api_token_is_required() -> None:
    with pytest.raises(MissingVariable, match="BIOIMP_API_TOKEN"):
        load({})
    environment = load(ENV)["services"]["supervisor"]["environment"]
    assert json.loads(environment["BIOIMP_TOKENS"]) == {"operator": TOKEN}


def test_controller_may_schedule_in_real_time_and_state_lives_on_volumes() -> None:
    document = load(ENV)
    for name in ("controller", "gateway-controller"):
        controller = document["services"][name]
        assert controller["cap_add"] == ["SYS_NICE"], name
        assert controller["ulimits"] == {"rtprio": 99, "memlock": {"soft": -1, "hard": -1}}, name
    supervisor, recorder = document["services"]["supervisor"], document["services"]["recorder"]
    state_dir = bioimp_argv(supervisor)[bioimp_argv(supervisor).index("--state-dir") + 1]
    assert supervisor["volumes"][0] == f"state:{state_dir}"
    assert recorder["volumes"][0] == "recordings:/recordings"
    out = bioimp_argv(recorder)[bioimp_argv(recorder).index("--out") + 1]
    assert out.startswith("/recordings/") and "$(date" in out  # a new file per start
    tls = {f"tls-{n}" for n in (ROUTER, "controller", "robot", "supervisor", "recorder")}
    assert set(document["volumes"]) == {"state", "recordings", *tls}


@pytest.mark.parametrize(
    ("profiles", "robot_side", "controller"),
    [
        (dotenv()["COMPOSE_PROFILES"], "sim", "controller"),
        ("gateway", "gateway", "gateway-controller"),
        ("ros2", "ros2-gateway", "ros2-controller"),
    ],
    ids=["default", "gateway", "ros2"],
)
def test_a_profile_picks_the_robot_side_and_the_controllers_clock(
    profiles: str, robot_side: str, controller: str
) -> None:
    services = load(ENV)["services"]
    active = active_services({"services": services}, set(profiles.split(",")))
    assert set(active) == {"certs", "router", robot_side, controller, "supervisor", "recorder"}
    for name, service in active.items():
        missing = set(service.get("depends_on", {})) - set(active)
        assert not missing, f"{name} depends on disabled {missing}"
    assert set(dotenv()) == {"COMPOSE_PROFILES"}, ".env is committed: no secrets in it"
    # The two controllers differ by the clock only, as in `bioimp up --backend gateway`.
    sim_argv, hw_argv = (
        bioimp_argv(services["controller"]),
        bioimp_argv(services[controller if controller != "controller" else "gateway-controller"]),
    )
    assert hw_argv == [*sim_argv[:3], "--clock", "internal", *sim_argv[3:]]
    ignore = {"command", "profiles"}
    assert {k: v for k, v in services["controller"].items() if k not in ignore} == {
        k: v for k, v in services["gateway-controller"].items() if k not in ignore
    }


def every_command_line() -> list[list[str]]:
    services = load(ENV)["services"]
    lines = [bioimp_argv(services[name]) for name in BIOIMP_SERVICES]
    lines += [healthcheck_argv(services[name]) for name in BIOIMP_SERVICES]
    plain = load(ENV, PLAIN)["services"]
    lines += [bioimp_argv(plain[name]) for name in BIOIMP_SERVICES]
    return [*lines, list(services["certs"]["command"])]


def test_every_command_line_parses_with_the_real_cli() -> None:
    parser = build_parser()
    for argv in every_command_line():
        args = parser.parse_args(argv)  # exits (fails the test) on an unknown flag or choice
        assert args.command == argv[0]


def test_dockerfile_installs_the_project_once_and_runs_bioimp() -> None:
    instructions = dockerfile_instructions()
    assert [i for i in instructions if i[0] == "ENTRYPOINT"] == [("ENTRYPOINT", '["bioimp"]')]
    assert sum(1 for i in instructions if i[0] == "FROM") == 1
    installs = [arg for op, arg in instructions if op == "RUN" and "pip install" in arg]
    assert len(installs) == 1 and re.search(r"pip install .* \.( |$)", installs[0])
    # The system packages the image needs are ones CI installs and tests against.
    apt = next(arg for op, arg in instructions if op == "RUN" and "apt-get install" in arg)
    image_packages = {w for w in shlex.split(apt) if w.startswith("python3-")}
    ci_run = (REPO / ".ci" / "run").read_text()
    assert image_packages <= set(re.findall(r"python3[\w-]*", ci_run)), image_packages


def copied_sources() -> list[str]:
    sources = []
    for op, arg in dockerfile_instructions():
        if op == "COPY":
            sources += shlex.split(arg)[:-1]
    return sources


def test_the_image_copies_every_package_and_the_build_context_admits_them() -> None:
    import tomllib

    project = tomllib.loads((REPO / "pyproject.toml").read_text())
    packages = {p.rstrip("*") for p in project["tool"]["setuptools"]["packages"]["find"]["include"]}
    assert packages | {"pyproject.toml", "README.md"} == set(copied_sources())
    ignore = (REPO / ".dockerignore").read_text().split()
    assert ignore[ignore.index("*") :].count("*") == 1
    for source in copied_sources():
        assert f"!{source}" in ignore or f"!{source}/" in ignore, source


def test_the_image_install_runs_every_command_line(tmp_path: Path) -> None:
    """Build a wheel from only what the Dockerfile copies, install it, and parse every command
    line with the installed ``bioimp``, outside the source tree."""
    context = tmp_path / "context"
    context.mkdir()
    for source in copied_sources():
        copy = shutil.copytree if (REPO / source).is_dir() else shutil.copy2
        copy(REPO / source, context / source)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run(
        [*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(tmp_path), str(context)],
        check=True,
        capture_output=True,
        timeout=120,
    )
    target = tmp_path / "installed"
    wheel = next(tmp_path.glob("bioimp-*.whl"))
    subprocess.run(
        [*pip, "install", "--no-deps", "--target", str(target), str(wheel)],
        check=True,
        capture_output=True,
        timeout=120,
    )
    script = (
        "import json, sys, bioimp\n"
        "from bioimp.cli import build_parser\n"
        f"assert bioimp.__file__.startswith({str(target)!r}), bioimp.__file__\n"
        "parser = build_parser()\n"
        "for argv in json.loads(sys.argv[1]):\n"
        "    parser.parse_args(argv)\n"
        "print('parsed', len(json.loads(sys.argv[1])))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", script, json.dumps(every_command_line())],
        cwd=tmp_path,
        env={"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert f"parsed {len(every_command_line())}" in result.stdout
