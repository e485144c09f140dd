"""The experiments' process launcher: CPU placement of the lockstep chain."""

from __future__ import annotations

import os
from pathlib import Path

from bioimp.ops.process import Child, bioimp_argv, pair_placement, router_on_free_port


def test_the_lockstep_chain_shares_one_cpu_and_the_listeners_take_the_others() -> None:
    assert pair_placement(frozenset({0, 1})) == (frozenset({1}), frozenset({0}))
    assert pair_placement(frozenset({0, 2, 5})) == (frozenset({5}), frozenset({0, 2}))
    # One CPU: nothing to place, nothing pinned.
    assert pair_placement(frozenset({3})) == (None, None)


def router_on_a_free_port(
    log_dir: Path, cpus: frozenset[int] | None = None, batch: bool = False
) -> Child:
    def start(endpoint: str) -> Child:
        args = bioimp_argv("router", "--listen", endpoint, "--no-realtime")
        return Child("router", args, log_dir / "router.log", cpus=cpus, batch=batch)

    return router_on_free_port(start)[1]


def thread_cpus(pid: int) -> dict[int, frozenset[int]]:
    return {
        int(tid): frozenset(os.sched_getaffinity(int(tid)))
        for tid in os.listdir(f"/proc/{pid}/task")
    }


def test_a_chain_process_runs_every_thread_on_its_cpus_and_sched_batch(tmp_path: Path) -> None:
    cpu = frozenset({min(os.sched_getaffinity(0))})
    router = router_on_a_free_port(tmp_path, cpu, batch=True)
    try:
        threads = thread_cpus(router.popen.pid)
        assert len(threads) > 1  # Zenoh's runtime threads, started after the exec
        assert set(threads.values()) == {cpu}
        assert {os.sched_getscheduler(tid) for tid in threads} == {os.SCHED_BATCH}
    finally:
        code = router.stop()  # asserted after: an assert in here would hide the first failure
    assert code == 0, router.log_path.read_text()


def test_an_unpinned_process_runs_where_its_parent_may(tmp_path: Path) -> None:
    router = router_on_a_free_port(tmp_path)
    try:
        allowed = frozenset(os.sched_getaffinity(0))
        threads = thread_cpus(router.popen.pid)
        assert set(threads.values()) == {allowed}
        assert {os.sched_getscheduler(tid) for tid in threads} == {os.SCHED_OTHER}
    finally:
        code = router.stop()
    assert code == 0, router.log_path.read_text()
