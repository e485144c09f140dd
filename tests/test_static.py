"""Static checks run as tests: ruff (lint), mypy (types) and the import contracts (floors)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from tests.support import REPO

PACKAGES = ["bioimp", "schemas", "services", "bench"]


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", *args], cwd=REPO, capture_output=True, text=True, timeout=300
    )


def test_ruff() -> None:
    result = run("ruff", "check", *PACKAGES, "tests")
    assert result.returncode == 0, result.stdout + result.stderr


def test_mypy() -> None:
    result = run("mypy", *PACKAGES)
    assert result.returncode == 0, result.stdout + result.stderr


def test_import_contracts() -> None:
    # The floors of docs/architecture.md, as import-linter contracts in pyproject.toml.
    lint_imports = Path(sys.executable).parent / "lint-imports"
    result = subprocess.run(
        [str(lint_imports), "--no-cache"], cwd=REPO, capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stdout + result.stderr
