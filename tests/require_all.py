"""pytest plugin: with BIOIMP_REQUIRE_ALL=1 (set by .ci/run) a skipped test is a failed one.

Locally a test whose prerequisite is missing (Debian's chromium, ROS 1, network namespaces,
the source figures in ../shared/) is skipped with the reason; in CI every prerequisite is
installed, so a skip there means a test the README promises did not run, and CI must not pass.
Skips at collection (``importorskip``) fail as collection errors; expected failures (xfail)
are left as they are.
"""

from __future__ import annotations

import os
from collections.abc import Generator
from typing import Any

import pytest

REQUIRE_ALL = "BIOIMP_REQUIRE_ALL"


def required() -> bool:
    return os.environ.get(REQUIRE_ALL) == "1"


def _reason(longrepr: Any) -> str:
    # A skip's longrepr is (file, line, "Skipped: reason").
    return str(longrepr[2]) if isinstance(longrepr, tuple) else str(longrepr)


def _fail(report: pytest.TestReport | pytest.CollectReport) -> None:
    report.outcome = "failed"
    report.longrepr = (
        f"{REQUIRE_ALL}=1: a test the README promises was skipped: {_reason(report.longrepr)}"
    )


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(
    item: pytest.Item, call: pytest.CallInfo[None]
) -> Generator[None, Any, None]:
    outcome = yield
    report: pytest.TestReport = outcome.get_result()
    if report.skipped and required() and not hasattr(report, "wasxfail"):
        _fail(report)


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector: pytest.Collector) -> Generator[None, Any, None]:
    outcome = yield
    report: pytest.CollectReport = outcome.get_result()
    if report.skipped and required():
        _fail(report)
