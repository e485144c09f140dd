"""A live stack (router, realtime sawing sim, controller, supervisor) shared by the tests of
one module that leave it as they found it (the fuzzers, the REST checks). Module scope, not
package: a stack left running beside the kill tests' own would load the 2 cores they share.
The kill and restart tests start their own."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.faults.stack import Observer, Stack, live_stack


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Stack, Observer]]:
    yield from live_stack(tmp_path_factory)
