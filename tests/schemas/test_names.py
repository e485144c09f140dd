"""One definition of each name: the CLIs, settings and status take theirs from schemas."""

from __future__ import annotations

import argparse
from typing import get_args

import pytest

from bioimp.cli import build_parser
from schemas import keys
from schemas.messages import SCENARIOS, ScenarioState
from schemas.presets import PRESET_NAMES, PRESETS
from schemas.status import CONTROLLER_CLOCKS, ControllerStatus, Lifecycle
from services.controller.settings import ControllerSettings


def choices(command: str, option: str) -> list[str]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    action = next(a for a in sub.choices[command]._actions if option in a.option_strings)
    return list(action.choices or [])


def test_every_preset_has_its_name_and_every_name_a_preset() -> None:
    assert list(PRESETS) == list(PRESET_NAMES)


def test_the_controller_offers_exactly_the_contracts_presets_and_clocks() -> None:
    assert choices("controller", "--preset") == list(PRESET_NAMES)
    assert choices("controller", "--clock") == list(CONTROLLER_CLOCKS)
    assert get_args(ControllerSettings.model_fields["preset"].annotation) == PRESET_NAMES
    assert get_args(ControllerStatus.model_fields["clock"].annotation) == CONTROLLER_CLOCKS


def test_the_sim_offers_exactly_the_contracts_scenarios() -> None:
    assert choices("sim", "--scenario") == list(SCENARIOS)
    assert get_args(ScenarioState.model_fields["scenario"].annotation) == SCENARIOS


def test_the_lifecycle_in_status_is_the_one_the_runner_moves_through() -> None:
    assert ControllerStatus.model_fields["lifecycle"].annotation == Lifecycle
    assert get_args(Lifecycle) == ("inactive", "active", "faulted")


def test_service_names_are_one_literal() -> None:
    assert get_args(keys.ServiceName) == keys.SERVICES


@pytest.mark.parametrize("robot", ["baxter-left", "a", "r2.d2_x", "9" * 64])
def test_a_robot_id_is_one_key_chunk(robot: str) -> None:
    assert keys.check_robot_id(robot) == robot


@pytest.mark.parametrize("robot", ["", "-x", "a/b", "a*", "x" * 65, "a b"])
def test_anything_else_is_refused(robot: str) -> None:
    with pytest.raises(ValueError, match="one key chunk"):
        keys.check_robot_id(robot)
