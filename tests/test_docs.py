"""The docs say what the code does: every command's options, their environment variables, the
supervisor's routes, and the telemetry stream's refusals.

Convention for "the docs' option tables": a Markdown table in docs/*.md whose header's first
cell is ``option`` documents the command named as `` `bioimp <command>` `` in the nearest
heading above it (e.g. ``## `bioimp up` — ...``; a subcommand names both words,
`` `bioimp schemas export` ``). Each ``--option`` in its first column must be an option of
that command, and every option of every command and subcommand, read from the argparse
parsers ``bioimp.cli.build_parser()`` builds (nothing is run), must be in one of that
command's tables (``--help`` excepted). Every option reads ``BIOIMP_<FIELD>`` through the
command's settings class: where the variable is not ``--foo-bar`` -> ``BIOIMP_FOO_BAR`` (or
``--no-foo`` -> ``BIOIMP_FOO=false``), its row names it; an options table with an ``env``
column lists every setting of its command there.

docs/api.md's operations table (header ``method and path``; first column
`` `METHOD /path?query=&...` ``, paths relative to /api/v1 unless the app serves them at the
root) lists every route of the supervisor's app with its query parameters, and only those;
the app is built with ``create_app`` and never started, so no Zenoh session is opened.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import pkgutil
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import websockets.sync.client as ws_client
from fastapi.dependencies.models import Dependant
from fastapi.routing import APIRoute, APIWebSocketRoute
from pydantic_settings import BaseSettings
from websockets.exceptions import ConnectionClosed

from bench.cli import BenchSettings
from bioimp import cli
from bioimp.experiments.cli import ExperimentSettings
from bioimp.ops.health import HealthSettings
from bioimp.ops.router import RouterSettings
from bioimp.ops.secure import CertsSettings
from bioimp.ops.soak import SoakSettings
from bioimp.ops.up import UpSettings
from bioimp.runtime.cli import keep_env_to_self, settings_from_args
from services.baxter_gateway.settings import GatewaySettings
from services.controller.settings import ControllerSettings
from services.recorder.settings import RecorderSettings
from services.robot_sim.settings import SimSettings
from services.ros2_gateway.settings import Ros2GatewaySettings
from services.supervisor import routers
from services.supervisor.app import API, create_app
from services.supervisor.security import TokenSet
from services.supervisor.settings import SupervisorSettings
from tests.support import REPO, Proc, free_port, wait_until

DOCS = sorted((REPO / "docs").glob("*.md"))
SETTINGS: dict[str, type[BaseSettings]] = {
    "router": RouterSettings,
    "sim": SimSettings,
    "controller": ControllerSettings,
    "supervisor": SupervisorSettings,
    "gateway": GatewaySettings,
    "ros2-gateway": Ros2GatewaySettings,
    "record": RecorderSettings,
    "up": UpSettings,
    "health": HealthSettings,
    "certs": CertsSettings,
    "experiment": ExperimentSettings,
    "bench": BenchSettings,
    "soak": SoakSettings,
}
NOT_A_SETTING = {("record", "--info")}
"""Options that choose what a command does rather than set it (README says so)."""
COMMAND_IN_HEADING = re.compile(r"`bioimp ([a-z][a-z0-9-]*(?: [a-z]+)*)")
OPTION_IN_CELL = re.compile(r"`(--[a-z0-9][a-z0-9-]*)")
ROUTE_IN_CELL = re.compile(r"`(GET|PUT|PATCH|POST|DELETE|WS) (/[^`?\s]*)(?:\?([^`]*))?`")


def subcommands(
    parser: argparse.ArgumentParser, prefix: tuple[str, ...] = ()
) -> Iterator[tuple[str, argparse.ArgumentParser]]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield " ".join((*prefix, name)), sub
                yield from subcommands(sub, (*prefix, name))


COMMANDS = dict(subcommands(cli.build_parser()))


def options(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    return {
        name: action
        for action in parser._actions
        for name in action.option_strings
        if name.startswith("--") and name != "--help"
    }


@dataclass
class Table:
    where: str
    command: str | None
    header: list[str]
    rows: list[list[str]]


def cells(line: str) -> list[str]:
    return [c.strip() for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]]


def tables(path: Path) -> Iterator[Table]:
    lines = [*path.read_text().splitlines(), ""]  # a last line to look ahead to
    headings: list[tuple[int, str]] = []
    fenced = False
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("```"):
            fenced = not fenced
        elif not fenced and (heading := re.match(r"(#+) (.*)", line)):
            level = len(heading[1])
            headings = [h for h in headings if h[0] < level] + [(level, heading[2])]
        elif not fenced and line.startswith("|") and re.match(r"\|\s*:?-", lines[i + 1]):
            start = i
            i += 2
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                rows.append(cells(lines[i]))
                i += 1
            named = [m[1] for _, text in headings if (m := COMMAND_IN_HEADING.search(text))]
            yield Table(
                f"docs/{path.name}:{start + 1}", named[-1] if named else None, cells(line), rows
            )
            continue
        i += 1


OPTION_TABLES = [t for path in DOCS for t in tables(path) if t.header[0].lower() == "option"]


def documented_rows() -> dict[tuple[str, str], list[str]]:
    """(command, --option) -> the row documenting it."""
    rows = {}
    for table in OPTION_TABLES:
        for row in table.rows:
            for name in OPTION_IN_CELL.findall(row[0]):
                rows[(str(table.command), name)] = row
    return rows


def env_by_rule(name: str) -> str:
    return name.removeprefix("--").removeprefix("no-").replace("-", "_")


def test_every_option_is_in_its_commands_table_and_every_tabled_option_exists() -> None:
    problems = []
    for table in OPTION_TABLES:
        if table.command not in COMMANDS:
            problems.append(f"{table.where}: options table under no `bioimp <command>` heading")
            continue
        known = options(COMMANDS[table.command])
        for row in table.rows:
            for name in OPTION_IN_CELL.findall(row[0]):
                if name not in known:
                    problems.append(f"{table.where}: {name} is no option of bioimp {table.command}")
    documented = documented_rows()
    for command, parser in COMMANDS.items():
        for name in options(parser):
            if (command, name) not in documented:
                problems.append(f"bioimp {command} {name} is in no options table of docs/")
    assert not problems, "\n".join(problems)


def test_every_option_reads_its_environment_variable_as_documented() -> None:
    documented = documented_rows()
    problems = []
    for command, parser in COMMANDS.items():
        fields = SETTINGS[command].model_fields if command in SETTINGS else {}
        renamed = getattr(SETTINGS.get(command), "renamed", {})
        for name, action in options(parser).items():
            if (command, name) in NOT_A_SETTING:
                continue
            if action.dest in renamed:  # an old spelling: read as the new one, with a warning
                if name != f"--{action.dest.replace('_', '-')}":
                    problems.append(f"bioimp {command} {name}: an old spelling is its old flag")
                continue
            if action.dest not in fields:
                problems.append(f"bioimp {command} {name}: no setting {action.dest!r} to read")
            elif action.dest != env_by_rule(name):
                variable = f"BIOIMP_{action.dest.upper()}"
                if variable not in " ".join(documented.get((command, name), [])):
                    problems.append(f"bioimp {command} {name}: its row must name {variable}")
    for table in OPTION_TABLES:
        if "env" not in table.header or table.command not in SETTINGS:
            continue
        column = table.header.index("env")
        listed = {v for row in table.rows for v in re.findall(r"BIOIMP_[A-Z_]+", row[column])}
        fields = {f"BIOIMP_{name.upper()}" for name in SETTINGS[table.command].model_fields}
        problems += [f"{table.where}: {v} is not a setting" for v in sorted(listed - fields)]
        problems += [f"{table.where}: {v} is missing" for v in sorted(fields - listed)]
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize(
    ("argv", "variable", "value", "field", "expected", "flag"),
    [
        (["up"], "BIOIMP_PORT", "8123", "port", 8123, ["--port", "8124"]),
        (["up"], "BIOIMP_BACKEND", "gateway", "backend", "gateway", ["--backend", "sim"]),
        (["experiment", "sawing"], "BIOIMP_SEED", "7", "seed", 7, ["--seed", "8"]),
        (["experiment", "sawing"], "BIOIMP_ABLATION", "false", "ablation", False, ["--ablation"]),
        (["bench", "law"], "BIOIMP_QUICK", "true", "quick", True, None),
        (["bench", "law"], "BIOIMP_OUT", "/tmp/b.json", "out", Path("/tmp/b.json"), ["--out", "c"]),
        (["soak"], "BIOIMP_DURATION_S", "20", "duration_s", 20.0, ["--duration-s", "30"]),
        (["soak"], "BIOIMP_JSON_FILE", "/tmp/s.json", "json_file", Path("/tmp/s.json"), None),
        (["health"], "BIOIMP_TIMEOUT_S", "0.5", "timeout_s", 0.5, ["--timeout-s", "1.5"]),
        (["health"], "BIOIMP_HTTP", "http://h/", "http", "http://h/", ["--http", "http://i/"]),
        (["record"], "BIOIMP_OUT", "/tmp/r.mcap", "out", Path("/tmp/r.mcap"), ["--out", "/tmp/x"]),
    ],
)
def test_an_environment_variable_sets_the_option_and_a_flag_overrides_it(
    monkeypatch: pytest.MonkeyPatch,
    argv: list[str],
    variable: str,
    value: str,
    field: str,
    expected: object,
    flag: list[str] | None,
) -> None:
    parser = cli.build_parser()
    cls = SETTINGS[argv[0]]
    if not cls.model_fields[field].is_required():
        assert getattr(settings_from_args(cls, parser.parse_args(argv)), field) != expected
    monkeypatch.setenv(variable, value)
    assert getattr(settings_from_args(cls, parser.parse_args(argv)), field) == expected
    if flag is not None:
        given = settings_from_args(cls, parser.parse_args([*argv, *flag]))
        assert getattr(given, field) not in (expected, None)


def test_each_launcher_refuses_an_invalid_variable_before_starting_anything(
    procs: Callable[..., Proc],
) -> None:
    """Run as the commands themselves (whatever they would start, `procs` stops)."""
    cases = [
        ("BIOIMP_PORT", ["up"]),
        ("BIOIMP_DURATION_S", ["experiment", "sawing"]),
        ("BIOIMP_DURATION_S", ["bench", "law"]),
        ("BIOIMP_GAIN_PERIOD_S", ["soak"]),
        ("BIOIMP_TIMEOUT_S", ["health"]),
    ]
    started = [(v, procs(*argv, env={v: "-1"}, name=argv[0])) for v, argv in cases]
    wait_until(lambda: not any(p.alive() for _, p in started), 120, "the refusals")
    for variable, proc in started:
        assert proc.reap() == 2, proc.output  # exited() leaves it unreaped
        assert f"({variable}): " in proc.output, proc.output


def test_a_launcher_keeps_its_own_variables_from_the_services_it_starts(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("BIOIMP_DURATION_S", "20")
    monkeypatch.setenv("bioimp_seed", "3")
    monkeypatch.setenv("BIOIMP_TOKENS", '{"alice": "0123456789abcdef"}')
    keep_env_to_self(SoakSettings)
    assert "BIOIMP_DURATION_S" not in os.environ and "bioimp_seed" not in os.environ
    assert os.environ["BIOIMP_TOKENS"]  # not soak's: the supervisor may need it


def documented_routes() -> dict[tuple[str, str], set[str]]:
    (operations,) = [
        t for t in tables(REPO / "docs" / "api.md") if t.header[0] == "method and path"
    ]
    routes = {}
    for row in operations.rows:
        found = ROUTE_IN_CELL.fullmatch(row[0])
        assert found, f"docs/api.md operations row {row[0]!r} is not `METHOD /path`"
        method, path, query = found.groups()
        routes[(method, path)] = set(re.findall(r"([a-z_]+)=", query or ""))
    return routes


def query_names(dependant: Dependant) -> set[str]:
    """The query parameters of a route's endpoint and of its dependencies."""
    return {p.name for p in dependant.query_params}.union(
        *(query_names(d) for d in dependant.dependencies)
    )


def test_every_route_of_the_supervisor_is_in_the_api_docs(tmp_path: Path) -> None:
    app = create_app(SupervisorSettings(state_dir=tmp_path), TokenSet([]))
    in_schema = {
        (method.upper(), path): {p["name"] for p in op.get("parameters", []) if p["in"] == "query"}
        for path, item in app.openapi()["paths"].items()
        for method, op in item.items()
    }
    # WebSockets are not in OpenAPI: those of every router module (the app includes them all).
    streams = {
        ("WS", API + route.path): query_names(route.dependant)
        for info in pkgutil.iter_modules(routers.__path__)
        for route in importlib.import_module(f"{routers.__name__}.{info.name}").router.routes
        if isinstance(route, APIWebSocketRoute)
    }
    at_root = {  # outside /api/v1 and the schema: the dashboard, probes' aliases
        (method, route.path): set()
        for route in app.routes
        if isinstance(route, APIRoute)
        for method in route.methods
    }
    served = {**at_root, **in_schema, **streams}
    documented = {
        (method, API + path if (method, API + path) in served else path): query
        for (method, path), query in documented_routes().items()
    }
    required = {*in_schema, *streams}
    problems = [f"{m} {p} is not in docs/api.md" for m, p in sorted(required - set(documented))]
    problems += [
        f"docs/api.md: {m} {p} is not served" for m, p in documented if (m, p) not in served
    ]
    problems += [
        f"docs/api.md: {m} {p} documents query {sorted(q)}, served {sorted(served[(m, p)])}"
        for (m, p), q in documented.items()
        if (m, p) in required and q != served[(m, p)]
    ]
    assert streams and not problems, "\n".join(problems)


TOKEN = "docs-test-0123456789abcdef"


def refusal(url: str) -> dict[str, str]:
    """Open the stream and return the close reason, which must come with code 1008."""
    with ws_client.connect(url, open_timeout=30) as ws, pytest.raises(ConnectionClosed) as closed:
        ws.recv(timeout=30)
    frame = closed.value.rcvd
    assert frame is not None and frame.code == 1008, closed.value
    reason: dict[str, str] = json.loads(frame.reason)
    return reason


def test_the_stream_refuses_with_1008_and_a_structured_reason(
    procs: Callable[..., Proc], router: str, tmp_path: Path
) -> None:
    tokens = tmp_path / "tokens"
    tokens.write_text(f"docs:{TOKEN}\n")
    tokens.chmod(0o600)
    port = free_port()
    supervisor = procs(
        "supervisor", "--port", str(port), "--state-dir", str(tmp_path / "state"),
        "--token-file", str(tokens), "--require-read-token", "--connect", router,
    )  # fmt: skip
    supervisor.wait_output("supervisor ready", timeout=90)
    base = f"ws://127.0.0.1:{port}{API}/robots"

    too_fast = refusal(f"{base}/baxter-left/telemetry/stream?max_hz=51&token={TOKEN}")
    assert too_fast["error"] == "validation" and "max_hz" in too_fast["detail"]
    assert refusal(f"{base}/baxter-left/telemetry/stream?max_hz=abc")["error"] == "validation"
    assert refusal(f"{base}/baxter-left/telemetry/stream")["error"] == "unauthorized"
    assert refusal(f"{base}/baxter-left/telemetry/stream?token=wrong")["error"] == "forbidden"
    assert refusal(f"{base}/nobody/telemetry/stream?token={TOKEN}")["error"] == "not_found"
