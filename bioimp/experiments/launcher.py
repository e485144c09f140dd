"""Run the real distributed stack for one experiment: router, recorder, controller, sim.

Each is its own ``bioimp`` process on a private router (a free loopback port, so an
experiment never talks to a stack that happens to run on this machine), started in the order
that loses nothing: the recorder's subscription is routed before anything publishes, the
controller answers the gains queryable before the sim's first state, and the sim runs in
lockstep until its ``--duration-s``. Then the controller stops, the recorder writes what it
still holds and closes the file, and the router goes last.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import zenoh
from pydantic import BaseModel

from bioimp.arm.models import model as arm_model
from bioimp.ops.process import (
    DIRECT_LINK,
    Child,
    ChildFailed,
    bioimp_argv,
    ensure_alive,
    pair_placement,
    router_on_free_port,
    wait_for,
)
from bioimp.runtime.bus import Node, query
from bioimp.runtime.rejects import RejectCounter
from bioimp.runtime.settings import ServiceSettings
from schemas import keys
from schemas.messages import Ack, Gains
from schemas.status import RecorderStatus, RobotStatus

log = logging.getLogger("bioimp.experiment")

STARTUP_TIMEOUT_S = 60.0
"""Router, recorder, controller each up and visible within this (pybullet and imports are slow
on a loaded 2-core machine; a healthy start takes 1-3 s)."""
STOP_TIMEOUT_S = 10.0
"""SIGTERM, then SIGKILL after this; services stop within 1 s by contract."""
RECORDER_CLOSE_TIMEOUT_S = 120.0
"""The recorder drains its queue before closing: generous, a backlog is written, not lost."""
ROUTER_CONFIG = """{
  // The experiment's private router (and its peers' transport settings). In lockstep one state is in flight at a time, so a
  // router that waits for a starved subscriber (the recorder on a loaded machine) costs
  // nothing, while Zenoh's default (drop a DROP-congestion sample after 1 ms with 2 batches
  // queued) loses samples from the recording. Everything else is Zenoh's default.
  scouting: { multicast: { enabled: false } },
  transport: { link: { tx: { queue: {
    size: { real_time: 16, data: 16, data_low: 4 },
    congestion_control: { drop: { wait_before_drop: 100000 } },
  } } } },
}
"""
LOCKSTEP_STATE_TIMEOUT_S = 1.0
"""The controller's state_timeout_s for the run (the contract's maximum; default 0.05 s).
In lockstep simulated time stands still while the controller thinks, so a state's wall-clock
age says nothing about the arm; on a loaded machine the 0.05 s default would make the
controller skip states and the run depend on the machine's load instead of the seed."""
LOCKSTEP_COMMAND_WAIT_S = 3.0
"""The sim's --lockstep-timeout-s (default 0.25 s), above LOCKSTEP_STATE_TIMEOUT_S for the
same reason: a slow answer delays the run instead of becoming a missed command."""


class StackError(RuntimeError):
    """A process of the stack failed to start or died: the run is not an experiment."""


def _cpu_list(cpus: frozenset[int] | None) -> str:
    return "any CPU" if cpus is None else "CPU " + ",".join(map(str, sorted(cpus)))


@contextlib.contextmanager
def _stack_errors() -> Iterator[None]:
    """A child that failed (exited, never ready) makes the run no experiment: StackError."""
    try:
        yield
    except ChildFailed as exc:
        raise StackError(str(exc)) from exc


@dataclass
class StackRun:
    mcap: Path
    wall_s: float
    """From the sim's start to its exit, s."""
    exit_codes: dict[str, int] = field(default_factory=dict)
    gains_ack: Ack | None = None
    cpu_s: dict[str, float] = field(default_factory=dict)
    """CPU seconds each process used over its whole life (start-up included)."""
    cpus: dict[str, list[int]] = field(default_factory=dict)
    """The CPUs each pinned process ran on (empty: none pinned, see bioimp.ops.process.pair_placement)."""


@dataclass(frozen=True)
class StackConfig:
    scenario: str
    seed: int
    duration_s: float
    preset: str
    mcap: Path
    log_dir: Path
    gains: Gains | None = None
    """Applied through the gains queryable before the sim starts (None: the preset as is)."""
    robot: str = keys.DEFAULT_ROBOT
    rate_hz: float = 1000.0
    """Control rate of sim and controller (the paper's is 1000)."""
    effects: str = "none"
    """The sim's non-ideal arm and partner (``bioimp sim --effects``; none: the ideal ones)."""
    model: str = "baxter-left"
    """The sim's arm (``bioimp sim --model``)."""
    latch_posture: bool = False
    """The controller holds the posture found at activation (``--latch-posture``), not its
    preset's q0: for gains whose q_desired is null (a gains set keeps the q0 the law holds)."""


Progress = Callable[[float, float], None]
"""Called with (simulated seconds done, simulated seconds planned)."""


def run_stack(
    config: StackConfig, stop: threading.Event, progress: Progress | None = None
) -> StackRun:
    """Run the stack once; raises StackError if any part fails, KeyboardInterrupt on ``stop``."""
    config.log_dir.mkdir(parents=True, exist_ok=True)
    started: list[Child] = []
    chain_cpus, other_cpus = pair_placement()
    if chain_cpus is not None:
        log.info(
            "CPUs: sim and controller on %s (SCHED_BATCH), router and recorder on %s",
            _cpu_list(chain_cpus),
            _cpu_list(other_cpus),
        )

    def start(name: str, *args: str, chain: bool = False) -> Child:
        cpus = chain_cpus if chain else other_cpus
        child = Child(
            name, bioimp_argv(*args), config.log_dir / f"{name}.log", cpus=cpus, batch=chain
        )
        started.append(child)
        return child

    exit_codes: dict[str, int] = {}
    try:
        router_config = config.log_dir / "router.json5"
        router_config.write_text(ROUTER_CONFIG)
        direct = (*DIRECT_LINK, "--zenoh-config", str(router_config))
        with _stack_errors():
            endpoint, router = router_on_free_port(
                lambda at: start(
                    "router", "router", "--listen", at, "--zenoh-config", str(router_config)
                ),
                STARTUP_TIMEOUT_S,
                stop,
            )
        connect = ["--connect", endpoint, "--robot", config.robot]
        with Node.open(ServiceSettings(connect=[endpoint]), stop=stop, wait_s=10) as node:
            rejects = RejectCounter("experiment")
            recorder_status = node.status_log(
                keys.status(config.robot, "recorder"), RecorderStatus, rejects, keep=16
            )
            robot_status = node.status_log(
                keys.status(config.robot, "robot"), RobotStatus, rejects, keep=16
            )

            def ready(child: Child, service: keys.ServiceName) -> None:
                with _stack_errors():
                    key = keys.health(config.robot, service)
                    child.wait_alive(node.session, key, STARTUP_TIMEOUT_S, stop, started)

            recorder = start(
                "recorder",
                "record",
                "--out",
                str(config.mcap),
                *connect,
                *direct,
            )
            ready(recorder, "recorder")  # its subscription is routed once its token is seen
            controller = start(
                "controller",
                "controller",
                "--preset",
                config.preset,
                "--rate-hz",
                f"{config.rate_hz:g}",
                "--no-realtime",
                *(("--latch-posture",) if config.latch_posture else ()),
                *connect,
                *direct,
                chain=True,
            )
            ready(controller, "controller")
            # The arm's own limits (its description's): Baxter's defaults do not fit others.
            limits = (
                arm_model(config.model)
                .description()
                .limits(state_timeout_s=LOCKSTEP_STATE_TIMEOUT_S, revision=1)
            )
            _set(node.session, keys.limits(config.robot), limits, "limits", started, stop)
            ack = None
            if config.gains is not None:
                # immediate: the run starts from these gains, not from a filter towards them
                gains = config.gains.model_copy(update={"immediate": True})
                ack = _set(node.session, keys.gains(config.robot), gains, "gains", started, stop)

            sim = start(
                "sim",
                "sim",
                "--clock",
                "lockstep",
                "--scenario",
                config.scenario,
                "--duration-s",
                f"{config.duration_s:g}",
                "--seed",
                str(config.seed),
                "--rate-hz",
                f"{config.rate_hz:g}",
                "--lockstep-timeout-s",
                f"{LOCKSTEP_COMMAND_WAIT_S:g}",
                "--effects",
                config.effects,
                *(() if config.model == "baxter-left" else ("--model", config.model)),
                *connect,
                *direct,
                chain=True,
            )
            sim_start = time.monotonic()
            others = [p for p in started if p is not sim]
            while sim.alive():
                _check_alive(others)
                if stop.is_set():
                    raise KeyboardInterrupt
                latest = robot_status.latest
                if progress is not None and latest is not None and latest.sim_time is not None:
                    progress(min(latest.sim_time, config.duration_s), config.duration_s)
                stop.wait(0.1)
            wall = time.monotonic() - sim_start
            exit_codes["sim"] = sim.stop()
            if exit_codes["sim"] != 0:
                raise StackError(f"the sim exited with {exit_codes['sim']}:\n{sim.tail()}")
            if progress is not None:
                progress(config.duration_s, config.duration_s)
            exit_codes["controller"] = controller.stop(STOP_TIMEOUT_S)
            quiet_since = time.time_ns()

            # Everything the sim and controller sent has left them before they exited; a
            # recorder status stamped after that with an empty queue has it all in its writer.
            def caught_up() -> bool:
                last = recorder_status.latest
                return last is not None and last.stamp_ns > quiet_since and last.queue_depth == 0

            with _stack_errors():
                wait_for(
                    caught_up,
                    RECORDER_CLOSE_TIMEOUT_S,
                    "the recorder to catch up",
                    [recorder, router],
                    stop,
                )
        exit_codes["recorder"] = recorder.stop(RECORDER_CLOSE_TIMEOUT_S)
        exit_codes["router"] = router.stop(STOP_TIMEOUT_S)
        if exit_codes["recorder"] != 0:
            raise StackError(
                f"the recorder exited with {exit_codes['recorder']}:\n{recorder.tail()}"
            )
        cpu = {p.name: round(p.cpu_s, 2) for p in started if p.cpu_s is not None}
        cpus = {p.name: sorted(p.cpus) for p in started if p.cpus is not None}
        return StackRun(config.mcap, wall, exit_codes, ack, cpu, cpus)
    finally:
        for proc in reversed(started):  # robot side first: never a commanded arm without a sim
            if proc.returncode is None:
                proc.stop(RECORDER_CLOSE_TIMEOUT_S if proc.name == "recorder" else STOP_TIMEOUT_S)


def _check_alive(procs: Sequence[Child]) -> None:
    with _stack_errors():
        ensure_alive(*procs)


def _set(
    session: zenoh.Session,
    key: str,
    value: BaseModel,
    what: str,
    procs: Sequence[Child],
    stop: threading.Event,
) -> Ack:
    """Set ``value`` through the contract's queryable, the way an operator would."""
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    while True:
        for reply in query(session, key, Ack, value, timeout=2.0):
            if reply.value is not None:
                return reply.value
            if reply.error is not None and reply.error.error != "refused":
                raise StackError(f"the controller refused the {what}: {reply.error.detail}")
        _check_alive(procs)
        if stop.is_set():
            raise KeyboardInterrupt
        if time.monotonic() > deadline:
            raise StackError(f"no controller answered the {what} set")
