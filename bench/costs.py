"""What one tick costs besides the transport: the stack's own work, stage by stage, in-process.

The sim's physics (``ArmSim``, sawing), the controller's ``Runner`` (input checks, law,
saturation) and the codec calls both services make, run as one closed loop in this process,
each stage timed every tick. With the raw RTT and the thread hop from the transport benchmark,
they predict what the loop latency and the lockstep period should be, so the difference from
the measured figures is what scheduling and wake-ups cost on top.
"""

from __future__ import annotations

import gc
import time
from typing import Any

from bench.report import tails_us
from bioimp.runtime.rejects import RejectCounter
from schemas.codec import decode, encode, encoding_of
from schemas.messages import JointCommand, JointState, SafetyLimits
from schemas.presets import preset
from schemas.robot import joint_names

STAGES = (
    "sim_physics_step",
    "sim_state_encode",
    "controller_state_decode",
    "controller_update",
    "controller_command_encode",
    "sim_command_decode",
    "controller_adaptation_encode",
)
CRITICAL = STAGES[1:6]
"""From the state's stamp to the command's arrival: what the loop latency adds to a raw RTT."""


def measure(ticks: int) -> dict[str, Any]:
    from services.controller.runner import Runner
    from services.robot_sim.core import ArmSim

    names = list(joint_names("left"))
    state_encoding = encoding_of(JointState)
    command_encoding = encoding_of(JointCommand)
    sim = ArmSim("sawing")
    runner = Runner(preset("sawing"), SafetyLimits(), RejectCounter("bench costs"))
    samples: dict[str, list[int]] = {name: [] for name in STAGES}
    clock = time.perf_counter_ns
    torque: list[float] | None = None
    gc.collect()
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        for tick in range(ticks + 200):
            t0 = clock()
            sim.step(torque)
            t1 = clock()
            payload = encode(
                JointState.model_construct(
                    seq=sim.steps,
                    stamp_ns=time.time_ns(),
                    name=names,
                    position=sim.q.tolist(),
                    velocity=sim.qd.tolist(),
                    effort=sim.effort.tolist(),
                    sim_time=sim.sim_time,
                )
            )
            t2 = clock()
            state = decode(JointState, payload, state_encoding)
            t3 = clock()
            if not isinstance(state, JointState):
                raise RuntimeError(f"the sim's own state was rejected: {state}")
            # "now" = the stamp: a preempted benchmark must not age the state out.
            answer = runner.update(state, state.stamp_ns)
            t4 = clock()
            command_torque, out = answer.torque, answer.output
            if command_torque is None:
                raise RuntimeError(f"the runner commanded nothing: {runner.lifecycle_reason}")
            command_payload = encode(
                JointCommand(
                    seq=tick, stamp_ns=time.time_ns(), state_seq=state.seq, effort=command_torque
                )
            )
            t5 = clock()
            command = decode(JointCommand, command_payload, command_encoding)
            t6 = clock()
            assert out is not None and isinstance(command, JointCommand)
            encode(
                out.message(
                    seq=tick, stamp_ns=time.time_ns(), state_seq=state.seq, torque=command_torque
                )
            )
            t7 = clock()
            torque = command.effort
            if tick >= 200:  # after warm-up
                for name, duration in zip(
                    STAGES,
                    (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5, t7 - t6),
                    strict=True,
                ):
                    samples[name].append(duration)
    finally:
        if gc_was_enabled:
            gc.enable()
        sim.close()
    stages = {name: tails_us(values) for name, values in samples.items()}
    critical = [sum(parts) for parts in zip(*(samples[n] for n in CRITICAL), strict=True)]
    whole_step = [sum(parts) for parts in zip(*(samples[n] for n in STAGES[:6]), strict=True)]
    return {
        "ticks": ticks,
        "stages": stages,
        "loop_critical_path": tails_us(critical),
        "lockstep_step_work": tails_us(whole_step),
    }


def rows(result: dict[str, Any]) -> list[tuple[str, Any, str]]:
    out: list[tuple[str, Any, str]] = []
    for name, tails in result["stages"].items():
        note = (
            f"{tails['count']} ticks, p99 {tails['p99_us']}"
            if name == STAGES[0]
            else (f"p99 {tails['p99_us']}")
        )
        out.append((f"{name} p50 us", tails["p50_us"], note))
    crit, step = result["loop_critical_path"], result["lockstep_step_work"]
    out.append(("loop critical path p50 us", crit["p50_us"], "state encode .. command decode"))
    out.append(("lockstep step work p50 us", step["p50_us"], "physics + critical path"))
    return out
