"""Renamed settings: the old spelling (keyword, flag, BIOIMP_ variable) still works, warns once."""

from __future__ import annotations

import argparse
import os
import re
import warnings
from collections.abc import Callable

import pytest

from bench import cli as bench_cli
from bench.cli import BenchSettings
from bioimp.experiments import cli as experiment_cli
from bioimp.experiments.cli import ExperimentSettings
from bioimp.ops import health, soak
from bioimp.ops.health import HealthSettings
from bioimp.ops.soak import SoakSettings
from bioimp.runtime import settings as runtime_settings
from bioimp.runtime.cli import keep_env_to_self, settings_from_args
from bioimp.runtime.settings import CommandSettings
from services.baxter_gateway import cli as gateway_cli
from services.baxter_gateway.settings import GatewaySettings
from services.controller import cli as controller_cli
from services.controller.settings import ControllerSettings
from services.recorder import cli as recorder_cli
from services.recorder.settings import RecorderSettings
from services.robot_sim import cli as sim_cli
from services.robot_sim.settings import SimSettings
from tests.support import REPO

AddArguments = Callable[[argparse.ArgumentParser], None]
RENAMED: list[tuple[type[CommandSettings], AddArguments, list[str], str, str]] = [
    # settings, its CLI, positional arguments it needs, an old name, a valid value
    (ControllerSettings, controller_cli.add_arguments, [], "status_period", "0.5"),
    (SimSettings, sim_cli.add_arguments, [], "rate", "200"),
    (SimSettings, sim_cli.add_arguments, [], "duration", "2.5"),
    (SimSettings, sim_cli.add_arguments, [], "saw_frequency", "1.5"),
    (SimSettings, sim_cli.add_arguments, [], "lockstep_timeout", "2.5"),
    (SoakSettings, soak.add_arguments, [], "duration", "30"),
    (SoakSettings, soak.add_arguments, [], "gain_period", "2.5"),
    (HealthSettings, health.add_arguments, [], "timeout", "1.5"),
    (ExperimentSettings, experiment_cli.add_arguments, ["sawing"], "duration", "12"),
    (ExperimentSettings, experiment_cli.add_arguments, ["sawing"], "rate", "500"),
    (BenchSettings, bench_cli.add_arguments, ["law"], "duration", "7"),
    (BenchSettings, bench_cli.add_arguments, ["law"], "baseline_duration", "3"),
    (GatewaySettings, gateway_cli.add_arguments, [], "state_rate_hint", "50"),
]
EVERY_RENAMED = [RecorderSettings, *{case[0] for case in RENAMED}]


@pytest.fixture(autouse=True)
def fresh_warnings(monkeypatch: pytest.MonkeyPatch) -> None:
    """Each test starts as a fresh process would: no old spelling warned about yet."""
    monkeypatch.setattr(runtime_settings, "_warned", set())
    for cls in EVERY_RENAMED:
        for old, new in cls.renamed.items():
            monkeypatch.delenv(f"BIOIMP_{old.upper()}", raising=False)
            monkeypatch.delenv(f"BIOIMP_{new.upper()}", raising=False)


def parse(add_arguments: object, *argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_arguments(parser)  # type: ignore[operator]
    return parser.parse_args(argv)


def test_the_old_keyword_is_taken_as_the_new_field_with_one_warning_naming_it() -> None:
    with pytest.warns(DeprecationWarning, match=r"rate \(--rate\) is deprecated, use rate_hz"):
        first = ControllerSettings(**{"rate": 500.0})  # type: ignore[arg-type]
    assert first.rate_hz == 500.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a second use in the same process stays quiet
        assert ControllerSettings(**{"rate": 250.0}).rate_hz == 250.0  # type: ignore[arg-type]
        assert ControllerSettings(rate_hz=100.0).rate_hz == 100.0


def test_the_old_variable_is_read_below_the_new_one(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("BIOIMP_RATE", "250")
    with pytest.warns(DeprecationWarning, match="BIOIMP_RATE is deprecated, use rate_hz"):
        assert ControllerSettings().rate_hz == 250.0
    monkeypatch.setenv("BIOIMP_RATE_HZ", "500")  # the new spelling wins
    assert ControllerSettings().rate_hz == 500.0


def test_the_old_flag_works_and_overrides_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("BIOIMP_RATE_HZ", "500")
    with pytest.warns(DeprecationWarning, match="use rate_hz"):
        old = settings_from_args(
            ControllerSettings, parse(controller_cli.add_arguments, "--rate", "2000")
        )
    assert old.rate_hz == 2000.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        new = settings_from_args(
            ControllerSettings, parse(controller_cli.add_arguments, "--rate-hz", "100")
        )
    assert new.rate_hz == 100.0


def test_the_recorders_duration_carries_its_unit(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:  # type: ignore[no-untyped-def]
    out = str(tmp_path / "r.mcap")
    with pytest.warns(DeprecationWarning, match="use duration_s"):
        args = parse(recorder_cli.add_arguments, "--out", out, "--duration", "3")
        assert settings_from_args(RecorderSettings, args).duration_s == 3.0
    monkeypatch.setenv("BIOIMP_DURATION", "4")
    assert RecorderSettings(out=tmp_path / "r.mcap").duration_s == 4.0
    args = parse(recorder_cli.add_arguments, "--out", out, "--duration-s", "5")
    assert settings_from_args(RecorderSettings, args).duration_s == 5.0


def test_a_launcher_keeps_the_old_spelling_of_its_own_variables_too(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("BIOIMP_RATE", "250")
    monkeypatch.setenv("BIOIMP_RATE_HZ", "250")
    keep_env_to_self(ControllerSettings)
    assert "BIOIMP_RATE" not in os.environ and "BIOIMP_RATE_HZ" not in os.environ


@pytest.mark.parametrize(
    ("cls", "add_arguments", "argv", "old", "value"),
    RENAMED,
    ids=[f"{case[0].__name__}-{case[3]}" for case in RENAMED],
)
def test_each_renamed_setting_takes_its_old_flag_and_variable_with_a_warning(
    monkeypatch: pytest.MonkeyPatch,
    cls: type[CommandSettings],
    add_arguments: AddArguments,
    argv: list[str],
    old: str,
    value: str,
) -> None:
    new = cls.renamed[old]
    assert new in cls.model_fields and new.endswith(("_s", "_hz"))
    old_flag, new_flag = f"--{old.replace('_', '-')}", f"--{new.replace('_', '-')}"
    with pytest.warns(DeprecationWarning, match=rf"\({old_flag}\) is deprecated, use {new} "):
        by_flag = settings_from_args(cls, parse(add_arguments, *argv, old_flag, value))
    assert getattr(by_flag, new) == float(value)

    monkeypatch.setattr(runtime_settings, "_warned", set())
    monkeypatch.setenv(f"BIOIMP_{old.upper()}", value)
    with pytest.warns(DeprecationWarning, match=f"BIOIMP_{old.upper()} is deprecated, use {new} "):
        assert getattr(cls(), new) == float(value)

    monkeypatch.delenv(f"BIOIMP_{old.upper()}")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the new spelling is quiet
        by_new_flag = settings_from_args(cls, parse(add_arguments, *argv, new_flag, value))
        assert getattr(by_new_flag, new) == float(value)


def test_the_project_itself_passes_no_old_spelling() -> None:
    """Only the CLI line defining an old flag (``add_old_spelling``) may spell it: whatever
    starts a service (launchers, compose files, tests) passes the new flag, so the project
    never logs its own deprecation warnings."""
    olds = {f"--{old.replace('_', '-')}" for cls in EVERY_RENAMED for old in cls.renamed}
    alternatives = "|".join(sorted(map(re.escape, olds)))
    quoted = re.compile(rf"""["']({alternatives})["'\s]""")
    files = [
        *(
            p
            for top in ("bioimp", "services", "bench", "tests")
            for p in (REPO / top).rglob("*.py")
        ),
        *REPO.glob("compose*.yaml"),
        *(p for p in (REPO / "deploy").rglob("*") if p.is_file()),
    ]
    problems = []
    for path in files:
        if path.name == "test_settings.py":
            continue
        text = path.read_text()
        for match in quoted.finditer(text):
            defined = text[: match.start()].endswith("add_old_spelling(parser, ")
            if not defined and "deprecated spelling" not in text[match.end() : match.end() + 120]:
                line = text.count("\n", 0, match.start()) + 1
                problems.append(f"{path.relative_to(REPO)}:{line}: {match[1]}")
    assert not problems, "\n".join(problems)
