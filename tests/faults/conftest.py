"""A live stack (router, realtime sawing sim, controller, supervisor) shared by the tests of
one module that leave it as they found it (the fuzzers, the REST checks). Module scope, not
package: a stack left running beside the kill tests' own would load the 2 cores they share.
The kill and restart tests start their own."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.faults.stack import ModuleProcs, Observer, Stack


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Stack, Observer]]:
    log_dir: Path = tmp_path_factory.mktemp("live")
    procs = ModuleProcs(log_dir)
    observer: Observer | None = None
    try:
        stack = Stack(procs, log_dir)
        observer = stack.start_all()
        yield stack, observer
    finally:
        if observer is not None:
            observer.close()
        procs.close()
