"""The transport's own limit: raw zenoh-python ping-pong between two processes via a router.

Two ``python -m bench.transport_peer`` processes talk through a real ``bioimp router`` on
loopback, with the same session config (``bioimp.runtime.bus.open_session``), QoS (``CONTROL``) and
payload sizes as the real JointState / JointCommand pair, but no encoding, no validation
and no thread hop on the answering side. Two phases: paced at 1 kHz (as the realtime sim)
and back-to-back (as lockstep). The loop and lockstep benchmarks divide their figures by
these, measured in the same run.
"""

from __future__ import annotations

import json
import math
import os
import random
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any

from bench.report import tails_us
from bioimp.ops.process import ChildFailed, ChildSetup, Group, chain_setup, router_on_free_port
from bioimp.runtime.bus import Latest
from bioimp.runtime.realtime import DeadlineTimer
from schemas.codec import encode
from schemas.messages import JointCommand, JointState
from schemas.robot import NEUTRAL_POSE, joint_names


def wire_sizes() -> dict[str, int]:
    """Bytes of a JointState / JointCommand as the sim and controller put them mid-run.

    Full-precision floats (what pybullet and the law produce), a five-digit seq and a real
    stamp: JSON length depends on the digits, so the sizes are those of typical samples.
    """
    rng = random.Random(7)
    seq = 54_321

    def noisy(scale: float, around: tuple[float, ...] = (0.0,) * 7) -> list[float]:
        return [x + rng.uniform(-scale, scale) for x in around]

    state = JointState(
        seq=seq,
        stamp_ns=time.time_ns(),
        name=list(joint_names("left")),
        position=noisy(0.05, NEUTRAL_POSE),
        velocity=noisy(0.3),
        effort=noisy(8.0),
        sim_time=seq * 1e-3 + math.ulp(seq * 1e-3),
    )
    command = JointCommand(seq=seq, stamp_ns=time.time_ns(), state_seq=seq, effort=noisy(8.0))
    return {"state_bytes": len(encode(state)), "command_bytes": len(encode(command))}


def os_floor(seconds: float) -> dict[str, Any]:
    """A pipe ping-pong with a child process at 1 kHz: two process wake-ups, no Zenoh.

    What any inter-process round trip costs on this machine before a byte of Zenoh runs.
    """
    child = subprocess.Popen(
        [sys.executable, "-m", "bench.echo_peer"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        bufsize=0,
    )
    assert child.stdin is not None and child.stdout is not None
    out_fd, in_fd = child.stdin.fileno(), child.stdout.fileno()
    message = b"12345678"
    rtts: list[int] = []
    try:
        for _ in range(100):  # the child has started once it answers
            os.write(out_fd, message)
            os.read(in_fd, len(message))
        timer = DeadlineTimer(1e-3)
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            timer.wait()
            sent = time.perf_counter_ns()
            os.write(out_fd, message)
            os.read(in_fd, len(message))
            rtts.append(time.perf_counter_ns() - sent)
    finally:
        child.stdin.close()
        try:
            child.wait(10)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait(5)
        child.stdout.close()
    return tails_us(rtts)


def thread_hop(seconds: float) -> dict[str, Any]:
    """``bioimp.runtime.bus.Latest`` handing a value to a waiting thread at 1 kHz: one thread wake-up.

    The hop a service pays between Zenoh's callback thread and its own loop thread.
    """
    mailbox: Latest[int] = Latest()
    delays: list[int] = []
    done = threading.Event()

    def consume() -> None:
        while not done.is_set():
            sent = mailbox.take(timeout=0.1)
            if sent is not None:
                delays.append(time.perf_counter_ns() - sent)

    consumer = threading.Thread(target=consume, name="bench-hop", daemon=True)
    consumer.start()
    timer = DeadlineTimer(1e-3)
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        timer.wait()
        mailbox.put(time.perf_counter_ns())
    done.set()
    mailbox.wake()
    consumer.join(1.0)
    return tails_us(delays)


def measure(
    group: Group,
    endpoint: str,
    paced_s: float,
    b2b_s: float,
    mode: str = "client",
    chain: bool = False,
    setup: ChildSetup | None = None,
) -> dict[str, Any]:
    """Ping-pong through the router at ``endpoint`` (mode client), or over a direct link
    between two peers that found each other through it (mode peer); with ``chain`` the two
    peers are placed as the experiments' lockstep sim and controller (one CPU, SCHED_BATCH,
    no SCHED_FIFO); ``setup`` places them otherwise (e.g. as ``bioimp up`` places its pair).
    The peers are stopped afterwards."""
    sizes = wire_sizes()
    key = f"bench/transport/{uuid.uuid4().hex[:8]}"
    out = group.log_dir / f"ping-{key.rsplit('/', 1)[1]}.json"
    common: tuple[str, ...] = ("--connect", endpoint, "--key", key, "--mode", mode)
    if chain:
        common += ("--no-realtime",)
        setup = chain_setup()
    pong = group.python(
        "pong",
        "-m",
        "bench.transport_peer",
        "pong",
        *common,
        "--reply-bytes",
        str(sizes["command_bytes"]),
        setup=setup,
    )
    pong.wait_output("pong ready")
    ping = group.python(
        "ping",
        "-m",
        "bench.transport_peer",
        "ping",
        *common,
        "--request-bytes",
        str(sizes["state_bytes"]),
        "--paced-s",
        str(paced_s),
        "--b2b-s",
        str(b2b_s),
        "--out",
        str(out),
        setup=setup,
    )
    if ping.wait_exit(paced_s + b2b_s + 60) is None:
        raise ChildFailed(f"ping still running after {paced_s + b2b_s + 60:.0f} s:\n{ping.tail()}")
    pong.stop()
    raw = json.loads(Path(out).read_text())
    paced, b2b = raw["paced"], raw["back_to_back"]
    b2b_rate = b2b["round_trips"] / b2b["elapsed_s"] if b2b["elapsed_s"] else None
    return {
        "load_average_1m": round(os.getloadavg()[0], 2),
        "mode": mode,
        "placement": "chain" if chain else ("pinned" if setup is not None else "free"),
        **sizes,
        "qos": "CONTROL (REAL_TIME, DROP, express)",
        "paced_1khz": {
            "rtt": tails_us(paced["rtt_ns"]),
            "lost": paced["lost"],
            "missed_deadlines": paced["missed_deadlines"],
            "seconds": paced_s,
        },
        "back_to_back": {
            "rtt": tails_us(b2b["rtt_ns"]),
            "lost": b2b["lost"],
            "round_trips_per_s": None if b2b_rate is None else round(b2b_rate, 1),
            "seconds": b2b_s,
        },
    }


def run(group: Group, quick: bool) -> dict[str, Any]:
    endpoint, _router = router_on_free_port(
        lambda at: group.bioimp("router", "router", "--listen", at)
    )
    return measure_all(group, endpoint, *((2.0, 1.0) if quick else (15.0, 10.0)))


def measure_all(group: Group, endpoint: str, paced_s: float, b2b_s: float) -> dict[str, Any]:
    """Through the router, the OS and thread-hop floors, the direct link, and the direct
    link placed as the experiments' lockstep chain."""
    result = measure(group, endpoint, paced_s, b2b_s)
    floor_s = min(paced_s / 3, 5.0)
    result["os_pipe_rtt_1khz"] = os_floor(floor_s)
    result["thread_hop_1khz"] = thread_hop(floor_s)
    result["direct"] = measure(group, endpoint, paced_s, b2b_s, mode="peer")
    result["chain"] = measure(group, endpoint, paced_s, b2b_s, mode="peer", chain=True)
    return result


def rows(result: dict[str, Any]) -> list[tuple[str, Any, str]]:
    paced, b2b = result["paced_1khz"], result["back_to_back"]
    sizes = f"{result['state_bytes']} B out, {result['command_bytes']} B back"
    out: list[tuple[str, Any, str]] = []
    for label, phase in (("1 kHz", paced), ("b2b", b2b)):
        rtt = phase["rtt"]
        for q in ("p50", "p99", "p99.9", "max"):
            note = f"{rtt['count']} round trips, {sizes}" if q == "p50" else ""
            out.append((f"{label} RTT {q} us", rtt.get(f"{q}_us"), note))
        out.append((f"{label} lost", phase["lost"], "no pong within 100 ms"))
    out.append(("b2b round trips/s", b2b["round_trips_per_s"], "incl. waking the pinger"))
    floor, hop = result["os_pipe_rtt_1khz"], result["thread_hop_1khz"]
    out.append(("OS pipe RTT p50 us", floor.get("p50_us"), "1 kHz, 2 processes, no Zenoh"))
    out.append(("OS pipe RTT p99 us", floor.get("p99_us"), ""))
    out.append(("thread hop p50 us", hop.get("p50_us"), "1 kHz, bus.Latest put -> take"))
    out.append(("thread hop p99 us", hop.get("p99_us"), ""))
    direct = result.get("direct")
    if direct:
        d_paced, d_b2b = direct["paced_1khz"]["rtt"], direct["back_to_back"]
        out.append(("direct 1 kHz RTT p50 us", d_paced.get("p50_us"), "peers, own loopback link"))
        out.append(("direct 1 kHz RTT p99 us", d_paced.get("p99_us"), ""))
        out.append(("direct b2b RTT p50 us", d_b2b["rtt"].get("p50_us"), ""))
        out.append(("direct b2b round trips/s", d_b2b["round_trips_per_s"], ""))
    chain = result.get("chain")
    if chain:
        c_b2b = chain["back_to_back"]
        note = "direct, one CPU, SCHED_BATCH"
        out.append(("chain b2b RTT p50 us", c_b2b["rtt"].get("p50_us"), note))
        out.append(("chain b2b round trips/s", c_b2b["round_trips_per_s"], ""))
    return out
