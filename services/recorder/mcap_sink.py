"""Zenoh samples into an MCAP file: the receive callback only enqueues, one thread writes.

Each concrete key becomes one MCAP channel (topic = the key) with JSON message encoding and,
when the contract knows the key, the JSON Schema of its model attached, so Foxglove and any
MCAP reader can decode it. Log time is the receive time; the sender's ``stamp_ns`` becomes the
MCAP publish time and ``seq`` the MCAP sequence, so the payload stays byte-for-byte as sent.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, Literal

import zenoh
from mcap.writer import CompressionType, Writer

from schemas import model_for_key

log = logging.getLogger("bioimp.recorder")

METADATA_NAME = "bioimp.recorder"
"""Name of the MCAP metadata record holding the recorder's loss accounting."""

_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}
_SEQ_PREFIX = b'{"seq":'
_STAMP_PREFIX = b'"stamp_ns":'
_Item = tuple[str, bytes, str, int]  # key, payload, zenoh encoding, receive time ns
WRITER_PERIOD_S = 0.01
"""The writer drains the queue every 10 ms instead of waking per sample: at 1 kHz lockstep
(3 samples per ms arriving one by one) a wake-up per sample cost a thread switch each, about
two thirds of the recorder's CPU. 10 ms of samples is ~30 records, far below a chunk."""


TELEMETRY_VIEW = "/telemetry/"
"""Keys of the <= 50 Hz views of the 1 kHz streams (schemas.keys.telemetry): not recorded."""


REORDER_WINDOW = 64
"""A message at most this many seqs late fills the gap it left: reordered, not lost."""


@dataclass(slots=True)
class _Channel:
    id: int
    messages: int = 0
    last_seq: int | None = None
    last_stamp: int | None = None
    seq_gaps: int = 0
    restarts: int = 0
    missing: set[int] = field(default_factory=set)
    """The seqs of the current gaps within REORDER_WINDOW of ``last_seq``."""


def seq_and_stamp(payload: bytes) -> tuple[int | None, int | None]:
    """``seq`` and ``stamp_ns`` of a contract message without parsing all of it.

    Every streamed model dumps ``seq`` then ``stamp_ns`` first (pydantic keeps field order and
    both live on the shared base), so the fast path reads two integers off the front; anything
    else is parsed in full, and a payload that is not a JSON object has neither.
    """
    if payload.startswith(_SEQ_PREFIX):
        comma = payload.find(b",", len(_SEQ_PREFIX))
        try:
            seq = int(payload[len(_SEQ_PREFIX) : comma])
            if seq < 0:
                raise ValueError("negative seq")
            stamp = None
            if payload.startswith(_STAMP_PREFIX, comma + 1):
                start = comma + 1 + len(_STAMP_PREFIX)
                end = payload.find(b",", start)
                stamp = int(payload[start : end if end > 0 else None].rstrip(b"}"))
            return seq, stamp
        except ValueError:
            pass
    try:
        value = json.loads(payload)
    except ValueError:
        return None, None
    if not isinstance(value, dict):
        return None, None
    fields = [value.get("seq"), value.get("stamp_ns")]
    seq_value, stamp_value = (v if isinstance(v, int) and v >= 0 else None for v in fields)
    return seq_value, stamp_value


@dataclass(frozen=True, slots=True)
class Counts:
    messages: int
    channels: int
    queue_overflows: int
    seq_gaps: int
    publisher_restarts: int
    queue_depth: int
    last_seq: dict[str, int] = field(default_factory=dict)

    @property
    def dropped(self) -> int:
        return self.queue_overflows + self.seq_gaps


class McapSink:
    """Owns the file and the writer thread. ``on_sample`` is safe on any Zenoh thread."""

    def __init__(
        self,
        path: Path,
        *,
        queue_size: int = 200_000,
        compression: Literal["zstd", "lz4", "none"] = "zstd",
        chunk_size: int = 1 << 20,
        keys: str = "",
        start: bool = True,
    ) -> None:
        """``start=False``: the writer thread waits for :meth:`start` (or ``close``), so a
        caller can see what the queue does while the writer is behind."""
        self.path = path
        self._keys = keys
        self._pending: deque[_Item] = deque()
        self._capacity = queue_size
        self._closing = threading.Event()
        self._overflow_lock = threading.Lock()
        self._overflows = 0
        self._refused: deque[tuple[str, int]] = deque()
        """(key, seq) of samples refused for a full queue, for the writer: counted once, as
        overflows, not again as seq gaps when the key's next seq arrives."""
        self._refused_seqs: dict[str, set[int]] = {}
        """The writer's copy of ``_refused``, by key, until the key's seq passes them."""
        self._messages = 0
        self._channels: dict[str, _Channel] = {}
        self._schemas: dict[str, int] = {}
        self._stream: BinaryIO = path.open("wb")
        self._writer = Writer(
            self._stream, chunk_size=chunk_size, compression=_COMPRESSION[compression]
        )
        self._writer.start(profile="", library="bioimp recorder")
        self._stream.flush()  # the header on disk at once: even a killed recorder leaves MCAP
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        if start:
            self.start()

    def start(self) -> None:
        self._thread.start()

    # --- Zenoh side: as little as possible -------------------------------------------------

    def on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if TELEMETRY_VIEW in key:  # every n-th of a stream recorded in full anyway
            return
        item = (
            key,
            sample.payload.to_bytes(),
            str(sample.encoding),
            time.time_ns(),
        )
        # deque.append is atomic; the length check may let a few past the bound under a race
        # between Zenoh threads, which is harmless: the bound is against unbounded growth.
        if len(self._pending) < self._capacity:
            self._pending.append(item)
        else:
            with self._overflow_lock:
                self._overflows += 1
            seq = seq_and_stamp(item[1])[0]  # parsed only when full: the writer is behind anyway
            if seq is not None:
                self._refused.append((item[0], seq))

    # --- writer thread ---------------------------------------------------------------------

    def _run(self) -> None:
        pending, write = self._pending, self._write
        while True:
            closing = self._closing.wait(WRITER_PERIOD_S)
            while pending:
                item = pending.popleft()
                try:
                    write(*item)
                except Exception:  # one bad sample must not end the recording
                    log.exception("cannot write a sample from %s", item[0])
            if closing:
                return

    def _channel(self, key: str, encoding: str, payload: bytes) -> _Channel:
        model = model_for_key(key)
        schema_id = 0
        if model is not None:
            schema_id = self._schemas.get(model.__name__, 0)
            if not schema_id:
                schema = json.dumps(model.model_json_schema()).encode()  # type: ignore[attr-defined]
                schema_id = self._writer.register_schema(model.__name__, "jsonschema", schema)
                self._schemas[model.__name__] = schema_id
            message_encoding = "json"
        elif encoding.startswith(("application/json", "text/json")) or payload[:1] in (b"{", b"["):
            message_encoding = "json"  # schemaless JSON: MCAP allows it, Foxglove shows it
        else:
            message_encoding = encoding or "application/octet-stream"
        channel_id = self._writer.register_channel(
            topic=key,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata={"zenoh_encoding": encoding},
        )
        channel = _Channel(channel_id)
        self._channels[key] = channel
        return channel

    def _write(self, key: str, payload: bytes, encoding: str, receive_ns: int) -> None:
        channel = self._channels.get(key) or self._channel(key, encoding, payload)
        seq, stamp = seq_and_stamp(payload)
        if seq is not None:
            refused = self._refused
            while refused:
                refused_key, refused_seq = refused.popleft()
                self._refused_seqs.setdefault(refused_key, set()).add(refused_seq)
            self._account(channel, seq, stamp, self._refused_seqs.get(key))
        self._writer.add_message(
            channel_id=channel.id,
            log_time=receive_ns,
            data=payload,
            publish_time=stamp if stamp is not None else receive_ns,
            sequence=(seq or 0) & 0xFFFFFFFF,
        )
        channel.messages += 1
        self._messages += 1

    @staticmethod
    def _account(channel: _Channel, seq: int, stamp: int | None, refused: set[int] | None) -> None:
        """Gaps, late arrivals, repeats and restarts of one key's seq; ``refused``: seqs this
        sink refused itself (already counted as queue overflows), removed once passed."""
        last, missing = channel.last_seq, channel.missing
        if last is None or seq > last:
            if last is not None and seq > last + 1:
                known = {r for r in refused if last < r < seq} if refused else set()
                channel.seq_gaps += seq - last - 1 - len(known)
                missing.update(
                    m for m in range(max(last + 1, seq - REORDER_WINDOW), seq) if m not in known
                )
            if refused:
                refused.difference_update([r for r in refused if r <= seq])
            if missing:
                channel.missing = {m for m in missing if m >= seq - REORDER_WINDOW}
            channel.last_seq, channel.last_stamp = seq, stamp
        elif seq in missing:  # late, not lost
            missing.discard(seq)
            channel.seq_gaps -= 1
        elif seq == last and stamp == channel.last_stamp:
            pass  # the same message delivered again: neither lost nor a restart
        else:  # backwards to a seq already seen: the publisher started again
            channel.restarts += 1
            missing.clear()
            channel.last_seq, channel.last_stamp = seq, stamp

    # --- both --------------------------------------------------------------------------------

    def counts(self) -> Counts:
        channels = list(self._channels.items())
        return Counts(
            messages=self._messages,
            channels=len(channels),
            queue_overflows=self._overflows,
            seq_gaps=sum(c.seq_gaps for _, c in channels),
            publisher_restarts=sum(c.restarts for _, c in channels),
            queue_depth=len(self._pending),
            last_seq={k: c.last_seq for k, c in channels if c.last_seq is not None},
        )

    def bytes_written(self) -> int:
        try:
            return self.path.stat().st_size
        except OSError:
            return 0

    def close(self) -> Counts:
        """Write everything queued, then the loss accounting and the MCAP summary."""
        if self._closed:
            return self.counts()
        self._closed = True
        self._closing.set()  # the writer drains what is queued, then stops
        if self._thread.ident is None:
            self.start()
        self._thread.join()
        counts = self.counts()
        self._writer.add_metadata(
            METADATA_NAME,
            {
                "keys": self._keys,
                "messages": str(counts.messages),
                "queue_overflows": str(counts.queue_overflows),
                "seq_gaps": str(counts.seq_gaps),
                "publisher_restarts": str(counts.publisher_restarts),
                "seq_gaps_by_key": json.dumps(
                    {k: c.seq_gaps for k, c in self._channels.items() if c.seq_gaps}
                ),
                "closed_ns": str(time.time_ns()),
            },
        )
        self._writer.finish()
        self._stream.close()
        return counts
