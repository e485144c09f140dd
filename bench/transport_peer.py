"""The two ends of the raw transport benchmark, each run as its own process.

    python -m bench.transport_peer pong --connect EP --key K --reply-bytes N
    python -m bench.transport_peer ping --connect EP --key K --request-bytes N --out FILE ...

``pong`` answers every ping from inside Zenoh's callback (no thread hop, no decoding): the
fastest any controller could answer. ``ping`` publishes from its main thread and records the
arrival time inside its own callback, so the RTT excludes waking the main thread; the
back-to-back rate does include that wake-up, as a lockstep simulator has to pay it too.
Both declare their publishers exactly as ``bioimp.runtime.bus.Publisher`` does, with the CONTROL QoS
and the encoding of the message they stand for, through ``bioimp.runtime.bus.open_session``.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

import zenoh

from bioimp.runtime.bus import CONTROL, Publisher, open_session
from bioimp.runtime.realtime import DeadlineTimer, prioritise_io
from bioimp.runtime.service import stop_on_signals
from bioimp.runtime.settings import ServiceSettings
from schemas.messages import JointCommand, JointState

SEQ_BYTES = 8
REPLY_TIMEOUT_S = 0.1


def pong(session: zenoh.Session, key: str, reply_bytes: int, stop: threading.Event) -> None:
    publisher = Publisher(session, f"{key}/pong", JointCommand, CONTROL)
    padding = b" " * (reply_bytes - SEQ_BYTES)
    put = publisher.put_raw

    def on_ping(sample: zenoh.Sample) -> None:
        put(sample.payload.to_bytes()[:SEQ_BYTES] + padding)

    subscriber = session.declare_subscriber(f"{key}/ping", on_ping)
    print("pong ready", flush=True)
    stop.wait()
    subscriber.undeclare()
    publisher.undeclare()


class Pinger:
    def __init__(self, session: zenoh.Session, key: str, request_bytes: int) -> None:
        self._publisher = Publisher(session, f"{key}/ping", JointState, CONTROL)
        self._padding = b" " * (request_bytes - SEQ_BYTES)
        self._arrived = threading.Event()
        self._expected = -1
        self._arrival_ns = 0
        self._seq = 0
        self.lost = 0
        self._subscriber = session.declare_subscriber(f"{key}/pong", self._on_pong)

    def _on_pong(self, sample: zenoh.Sample) -> None:
        now = time.perf_counter_ns()
        seq = int.from_bytes(sample.payload.to_bytes()[:SEQ_BYTES], "little")
        if seq == self._expected:
            self._arrival_ns = now
            self._arrived.set()

    def once(self, timeout: float = REPLY_TIMEOUT_S) -> int | None:
        """One round trip in ns, or None if the pong did not come back within ``timeout``."""
        self._seq += 1
        self._expected = self._seq
        self._arrived.clear()
        payload = self._seq.to_bytes(SEQ_BYTES, "little") + self._padding
        sent = time.perf_counter_ns()
        self._publisher.put_raw(payload)
        if not self._arrived.wait(timeout):
            self.lost += 1
            return None
        return self._arrival_ns - sent

    def warm_up(self, timeout_s: float = 20.0) -> None:
        """Until the route exists: 50 answered pings in a row."""
        deadline = time.monotonic() + timeout_s
        in_a_row = 0
        while in_a_row < 50:
            if time.monotonic() > deadline:
                raise TimeoutError("no pong within the warm-up: is the pong process running?")
            in_a_row = in_a_row + 1 if self.once(0.05) is not None else 0
        self.lost = 0

    def paced(self, duration_s: float, period_s: float = 1e-3) -> dict[str, object]:
        """One ping per period on absolute deadlines, as the realtime simulator publishes."""
        timer = DeadlineTimer(period_s)
        rtts: list[int] = []
        lost_before = self.lost
        end = time.perf_counter() + duration_s
        while time.perf_counter() < end:
            timer.wait()
            rtt = self.once()
            if rtt is not None:
                rtts.append(rtt)
        return {"rtt_ns": rtts, "lost": self.lost - lost_before, "missed_deadlines": timer.missed}

    def back_to_back(self, duration_s: float) -> dict[str, object]:
        """Each ping as soon as the previous pong arrived, as the lockstep simulator steps."""
        rtts: list[int] = []
        lost_before = self.lost
        start = time.perf_counter_ns()
        end = start + int(duration_s * 1e9)
        while (now := time.perf_counter_ns()) < end:
            rtt = self.once()
            if rtt is not None:
                rtts.append(rtt)
        elapsed = now - start
        return {
            "rtt_ns": rtts,
            "lost": self.lost - lost_before,
            "round_trips": len(rtts),
            "elapsed_s": elapsed / 1e9,
        }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.transport_peer", description=__doc__)
    parser.add_argument("role", choices=["ping", "pong"])
    parser.add_argument("--connect", required=True, help="the router's endpoint")
    parser.add_argument(
        "--mode",
        choices=["client", "peer"],
        default="client",
        help="client: through the router; peer: a direct loopback link found through it",
    )
    parser.add_argument("--key", required=True, help="key prefix, e.g. bench/transport/<id>")
    parser.add_argument("--reply-bytes", type=int, default=256, help="pong payload size")
    parser.add_argument("--request-bytes", type=int, default=512, help="ping payload size")
    parser.add_argument("--paced-s", type=float, default=5.0, help="seconds of 1 kHz pings")
    parser.add_argument("--b2b-s", type=float, default=5.0, help="seconds of back-to-back pings")
    parser.add_argument("--out", type=Path, help="ping: write the raw samples here as JSON")
    parser.add_argument(
        "--no-realtime",
        dest="realtime",
        action="store_false",
        help="leave Zenoh's threads at the scheduler they were started with (the experiments' "
        "lockstep chain: SCHED_BATCH) instead of SCHED_FIFO",
    )
    args = parser.parse_args(argv)

    stop = threading.Event()
    stop_on_signals(stop)
    settings = ServiceSettings(
        connect=[args.connect],
        mode=args.mode,
        listen=["tcp/127.0.0.1:0"] if args.mode == "peer" else [],
    )
    if args.realtime:
        prioritise_io()  # as the services do: Zenoh's threads at SCHED_FIFO where permitted
    with open_session(settings, stop=stop, wait_s=20) as session:
        if args.role == "pong":
            pong(session, args.key, args.reply_bytes, stop)
            return 0
        pinger = Pinger(session, args.key, args.request_bytes)
        pinger.warm_up()
        result = {
            "paced": pinger.paced(args.paced_s),
            "back_to_back": pinger.back_to_back(args.b2b_s),
        }
        text = json.dumps(result)
        if args.out:
            args.out.write_text(text)
        else:
            print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
