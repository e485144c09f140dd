"""Read compose.yaml and the Dockerfile the way Docker would, for tests that run what they say.

Only what these files use is implemented: YAML merge keys (PyYAML), ``${VAR}``, ``${VAR:-x}``
and ``${VAR:?message}`` interpolation, ``$$`` escapes, profiles, an override file (``-f
compose.yaml -f compose.plain.yaml``: its ``command`` replaces, its ``healthcheck`` merges, its
volumes replace those with the same container path), and the Dockerfile's instructions with
line continuations.
"""

from __future__ import annotations

import re
import shlex
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from tests.support import REPO

COMPOSE = REPO / "compose.yaml"
PLAIN = REPO / "compose.plain.yaml"
DOCKERFILE = REPO / "Dockerfile"
ROUTER_BY_NAME = "tls/router:7447"
PLAIN_ROUTER_BY_NAME = "tcp/router:7447"
TLS_DIR = "/etc/bioimp/tls"
"""Where each service's volume of certificates (its own only) is mounted."""
_VARIABLE = re.compile(
    r"\$\$|\$\{(?P<name>[A-Za-z_][A-Za-z0-9_]*)(?:(?P<op>:?[-?])(?P<arg>[^}]*))?\}"
)


class MissingVariable(ValueError):
    """A ``${VAR:?message}`` whose variable is unset or empty: compose refuses to start."""


def interpolate(text: str, env: Mapping[str, str]) -> str:
    def replace(match: re.Match[str]) -> str:
        if match.group(0) == "$$":
            return "$"
        name, op, arg = match.group("name"), match.group("op"), match.group("arg")
        value = env.get(name)
        unset = value is None or (op is not None and op.startswith(":") and value == "")
        if op is not None and op.endswith("?") and unset:
            raise MissingVariable(f"required variable {name} is missing a value: {arg}")
        if op is not None and op.endswith("-") and unset:
            return arg
        return value or ""

    return _VARIABLE.sub(replace, text)


def _interpolate_all(node: Any, env: Mapping[str, str]) -> Any:
    if isinstance(node, str):
        return interpolate(node, env)
    if isinstance(node, list):
        return [_interpolate_all(item, env) for item in node]
    if isinstance(node, dict):
        return {key: _interpolate_all(value, env) for key, value in node.items()}
    return node


def _target(volume: str) -> str:
    return volume.split(":")[1]


def _merge(base: dict[str, Any], override: Mapping[str, Any]) -> None:
    for name, changes in override.get("services", {}).items():
        service = base["services"][name]
        for key, value in changes.items():
            if key == "healthcheck":
                service[key] = {**service.get(key, {}), **value}
            elif key == "volumes":
                replaced = {_target(v) for v in value}
                kept = [v for v in service.get(key, []) if _target(v) not in replaced]
                service[key] = kept + list(value)
            else:
                service[key] = value


def load(env: Mapping[str, str], *overrides: Path) -> dict[str, Any]:
    document = yaml.safe_load(COMPOSE.read_text())
    for path in overrides:
        _merge(document, yaml.safe_load(path.read_text()))
    return dict(_interpolate_all(document, env))


def dotenv() -> dict[str, str]:
    """The variables compose reads from ``.env`` beside compose.yaml."""
    pairs = {}
    for line in (REPO / ".env").read_text().splitlines():
        if line.strip() and not line.lstrip().startswith("#"):
            name, _, value = line.partition("=")
            pairs[name.strip()] = value.strip()
    return pairs


def active_services(document: Mapping[str, Any], profiles: set[str]) -> dict[str, Any]:
    return {
        name: service
        for name, service in document["services"].items()
        if not service.get("profiles") or profiles & set(service["profiles"])
    }


def bioimp_argv(service: Mapping[str, Any]) -> list[str]:
    """The ``bioimp`` arguments a service runs (after the image's ENTRYPOINT ["bioimp"]).

    A service may wrap it in ``sh -c 'exec bioimp ...'`` (the recorder names its file by date).
    """
    command = list(service["command"])
    if service.get("entrypoint") == ["sh", "-c"]:
        words = shlex.split(command[0])
        assert words[:2] == ["exec", "bioimp"], f"sh -c must exec bioimp: {command[0]}"
        return words[2:]
    assert "entrypoint" not in service, "a bioimp service keeps the image's entrypoint"
    return command


def healthcheck_argv(service: Mapping[str, Any]) -> list[str]:
    """The ``bioimp`` arguments of a ``["CMD", "bioimp", ...]`` healthcheck."""
    test = list(service["healthcheck"]["test"])
    assert test[:2] == ["CMD", "bioimp"], f"healthcheck must run bioimp: {test}"
    return test[2:]


def with_router(argv: list[str], endpoint: str, by_name: str = ROUTER_BY_NAME) -> list[str]:
    """The same command line pointed at another router: the only change across hosts."""
    assert by_name in argv, f"{argv} does not connect to {by_name}"
    return [endpoint if word == by_name else word for word in argv]


def with_tls_dir(argv: list[str], directory: Path) -> list[str]:
    """The same command line reading its certificate directory from ``directory`` (where a
    host keeps what compose mounts at TLS_DIR)."""
    assert any(w.startswith(f"{TLS_DIR}/") for w in argv), f"{argv} uses no {TLS_DIR}"
    return [
        f"{directory}/{w[len(TLS_DIR) + 1 :]}" if w.startswith(f"{TLS_DIR}/") else w for w in argv
    ]


def dockerfile_instructions(path: Path = DOCKERFILE) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) in order, continuation lines joined, comments dropped."""
    joined, current = [], ""
    for line in path.read_text().splitlines():
        if not current and (not line.strip() or line.lstrip().startswith("#")):
            continue
        current += line.rstrip().removesuffix("\\") + " "
        if not line.rstrip().endswith("\\"):
            joined.append(current.strip())
            current = ""
    return [(text.split(None, 1)[0].upper(), text.split(None, 1)[1]) for text in joined]
