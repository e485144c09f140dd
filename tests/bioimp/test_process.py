"""The one process module: die with the parent (the fork race too), readiness by a real
service's liveliness token, stop, CPU seconds."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from bioimp.ops.process import Child, ChildFailed, Group, router_on_free_port
from bioimp.runtime.bus import Node, alive, query
from bioimp.runtime.settings import ServiceSettings
from schemas import keys
from schemas.messages import Gains
from tests.support import REPO, gone, wait_until

ROBOT = keys.DEFAULT_ROBOT

# The parent makes a ChildSetup, forks, and (with "dies") exits before the child, still
# between fork and exec, runs it: the child must see it was orphaned and exit, not run on.
FORK_RACE = r"""
import os, sys, time
from bioimp.ops.process import ChildSetup
marker, dies = sys.argv[1], sys.argv[2] == "dies"
setup = ChildSetup()
parent = os.getpid()
pid = os.fork()
if pid == 0:
    if dies:
        while os.getppid() == parent:  # until the kernel has re-parented us
            time.sleep(0.001)
    setup()
    open(marker, "w").write("ran on")
    os._exit(0)
print(pid, flush=True)
if not dies:
    os.waitpid(pid, 0)
"""


@pytest.mark.parametrize("dies", [False, True])
def test_a_child_whose_parent_died_before_its_setup_exits(tmp_path: Path, dies: bool) -> None:
    marker = tmp_path / "marker"
    out = subprocess.run(
        [sys.executable, "-c", FORK_RACE, str(marker), "dies" if dies else "lives"],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
        check=True,
    )
    child = int(out.stdout.split()[0])
    wait_until(lambda: gone(child), 30, "the forked child to finish")
    # The control: with its parent alive the same child runs on past its setup.
    assert marker.exists() is not dies


BENCHMARK = r"""
import sys, threading
from pathlib import Path
from bioimp.ops.process import Group
with Group(Path(sys.argv[1])) as group:
    child = group.python("sleeper", "-c", "import time; time.sleep(600)")
    print(f"child {child.pid}", flush=True)
    threading.Event().wait()
"""


def test_a_child_follows_a_parent_killed_with_sigkill(tmp_path: Path) -> None:
    parent = Child("parent", [sys.executable, "-c", BENCHMARK, str(tmp_path)], tmp_path / "p.log")
    try:
        line = wait_until(
            lambda: next((x for x in parent.output.splitlines() if x.startswith("child ")), None),
            60,
            "the parent's child",
        )
        assert line is not None
        pid = int(line.split()[1])
        assert not gone(pid)
        parent.kill()  # SIGKILL: the parent cannot stop its child itself
        wait_until(lambda: gone(pid), 30, "the child to follow its parent")
    finally:
        parent.stop()


def test_readiness_is_a_real_services_token_and_an_early_exit_fails_fast(tmp_path: Path) -> None:
    with Group(tmp_path) as group:
        endpoint, _router = router_on_free_port(
            lambda at: group.bioimp("router", "router", "--listen", at, "--no-realtime")
        )
        with Node.open(ServiceSettings(connect=[endpoint]), wait_s=10) as node:
            key = keys.health(ROBOT, "controller")
            bad = group.bioimp("bad", "controller", "--rate-hz", "-1", "--connect", endpoint)
            with pytest.raises(ChildFailed, match="exited early"):
                bad.wait_alive(node.session, key, 60)
            assert not alive(node.session, key)

            controller = group.bioimp(
                "controller", "controller", "--no-realtime", "--connect", endpoint
            )
            controller.wait_alive(node.session, key, 90)

            # Ready means serving: the token comes after its queryables. (A liveliness get is
            # answered through the router within its own 1 s timeout: asked until it is.)
            wait_until(lambda: alive(node.session, key) == [key], 10, "the token by a get")
            replies = query(node.session, keys.gains(ROBOT), Gains, timeout=5.0)
            assert [r.value is not None for r in replies] == [True]


def test_stop_kills_a_child_that_ignores_sigterm_and_reaping_reads_its_cpu_seconds(
    tmp_path: Path,
) -> None:
    busy = "import time\nwhile time.process_time() < 0.2: pass"
    worker = Child("worker", [sys.executable, "-c", busy], tmp_path / "worker.log")
    assert worker.wait_exit(60) == 0
    assert worker.cpu_s is not None and worker.cpu_s >= 0.2

    stubborn = "import signal, sys, time\nsignal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
    stubborn += "print('ignoring', flush=True)\ntime.sleep(600)"
    child = Child("stubborn", [sys.executable, "-c", stubborn], tmp_path / "stubborn.log")
    child.wait_output("ignoring", 60)
    assert child.stop(timeout_s=0.2) == -9
    assert gone(child.pid)
