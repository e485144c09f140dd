"""Renamed settings: the old spelling (keyword, flag, BIOIMP_ variable) still works, warns once."""

from __future__ import annotations

import argparse
import os
import warnings

import pytest

from bioimp.runtime import settings as runtime_settings
from bioimp.runtime.cli import keep_env_to_self, settings_from_args
from services.controller import cli as controller_cli
from services.controller.settings import ControllerSettings
from services.recorder import cli as recorder_cli
from services.recorder.settings import RecorderSettings


@pytest.fixture(autouse=True)
def fresh_warnings(monkeypatch: pytest.MonkeyPatch) -> None:
    """Each test starts as a fresh process would: no old spelling warned about yet."""
    monkeypatch.setattr(runtime_settings, "_warned", set())
    for name in ("BIOIMP_RATE", "BIOIMP_RATE_HZ", "BIOIMP_DURATION", "BIOIMP_DURATION_S"):
        monkeypatch.delenv(name, raising=False)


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
