"""The recorder process: subscribe to the keys, write MCAP, report status at 1 Hz."""

from __future__ import annotations

import logging
import threading
import time

from bioimp.runtime.bus import STATUS, Node
from schemas import keys
from schemas.status import RecorderStatus
from services.recorder.mcap_sink import Counts, McapSink
from services.recorder.settings import RecorderSettings

log = logging.getLogger("bioimp.recorder")

STATUS_PERIOD_S = 1.0


def _status(sink: McapSink, counts: Counts, seq: int) -> RecorderStatus:
    return RecorderStatus(
        seq=seq,
        stamp_ns=time.time_ns(),
        path=str(sink.path)[-1000:],
        messages=counts.messages,
        dropped=counts.dropped,
        channels=counts.channels,
        bytes_written=sink.bytes_written(),
        queue_overflows=counts.queue_overflows,
        seq_gaps=counts.seq_gaps,
        publisher_restarts=counts.publisher_restarts,
        queue_depth=counts.queue_depth,
        last_seq=counts.last_seq,
    )


def main(settings: RecorderSettings, stop: threading.Event) -> int:
    sink = McapSink(
        settings.out,
        queue_size=settings.queue_size,
        compression=settings.compression,
        chunk_size=settings.chunk_size,
        keys=settings.keys,
    )
    try:
        # The node undeclares in reverse on exit: the token first (peers stop counting on us),
        # then the subscription, then the status publisher; the sink closes after.
        with Node.open(settings, stop=stop) as node:
            status = node.publisher(keys.status(settings.robot, "recorder"), RecorderStatus, STATUS)
            node.raw_subscriber(settings.keys, sink.on_sample)
            # Declared after the subscriber: a peer that sees the token knows the router already
            # routes the keys to us (declarations travel in order on one session).
            node.token(keys.health(settings.robot, "recorder"))
            print(f"recorder ready: {settings.keys} -> {settings.out}", flush=True)
            started = time.monotonic()
            end = None if settings.duration_s is None else started + settings.duration_s
            next_status = started
            while not stop.is_set():
                now = time.monotonic()
                if end is not None and now >= end:
                    break
                if now >= next_status:
                    status.put(_status(sink, sink.counts(), status.next_seq()))
                    next_status += STATUS_PERIOD_S
                wake = next_status if end is None else min(next_status, end)
                stop.wait(max(0.0, wake - time.monotonic()))
    finally:
        counts = sink.close()
    log.info(
        "closed %s: %d messages on %d channels, %d dropped (%d queue overflows, %d seq gaps)",
        settings.out,
        counts.messages,
        counts.channels,
        counts.dropped,
        counts.queue_overflows,
        counts.seq_gaps,
    )
    return 0
