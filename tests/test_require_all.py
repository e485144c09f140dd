"""The CI guard itself: under BIOIMP_REQUIRE_ALL=1 every kind of skip fails, with its reason."""

from __future__ import annotations

import pytest

from tests.require_all import REQUIRE_ALL

SUITE = {
    "test_marker": """
import pytest
@pytest.mark.skipif(True, reason="needs Debian's chromium")
def test_dashboard(): pass
""",
    "test_fixture": """
import pytest
@pytest.fixture
def ros():
    pytest.skip("no ROS-capable Python")
def test_gateway(ros): pass
""",
    "test_module": """
import pytest
pytest.importorskip("no_such_module_for_this_test")
def test_browser(): pass
""",
    "test_fine": """
import pytest
def test_runs(): pass
@pytest.mark.xfail(reason="known", strict=True)
def test_expected_failure(): assert False
""",
}


@pytest.fixture
def suite(pytester: pytest.Pytester) -> pytest.Pytester:
    pytester.makepyfile(**SUITE)
    return pytester


def test_skips_fail_with_their_reason_when_required(
    suite: pytest.Pytester, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(REQUIRE_ALL, "1")
    result = suite.runpytest("-p", "tests.require_all", "--continue-on-collection-errors")
    # Skips in setup (markers, fixtures) and at collection become errors: the run fails.
    result.assert_outcomes(passed=1, errors=3, xfailed=1)
    out = result.stdout.str()
    for reason in ("needs Debian's chromium", "no ROS-capable Python", "no_such_module"):
        assert f"{REQUIRE_ALL}=1: a test the README promises was skipped" in out
        assert reason in out, out
    assert result.ret != 0


def test_skips_stay_skips_without_the_flag(
    suite: pytest.Pytester, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv(REQUIRE_ALL, raising=False)
    result = suite.runpytest("-p", "tests.require_all")
    result.assert_outcomes(passed=1, skipped=3, xfailed=1)
    assert result.ret == 0
