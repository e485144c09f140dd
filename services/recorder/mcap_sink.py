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


@dataclass(slots=True)
class _Channel:
    id: int
    messages: int = 0
    last_seq: int | None = None
    seq_gaps: int = 0
    restarts: int = 0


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
    ) -> None:
        self.path = path
        self._keys = keys
        self._pending: deque[_Item] = deque()
        self._capacity = queue_size
        self._closing = threading.Event()
        self._overflow_lock = threading.Lock()
        self._overflows = 0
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
            last = channel.last_seq
            if last is not None:
                if seq > last + 1:
                    channel.seq_gaps += seq - last - 1
                elif seq <= last:
                    channel.restarts += 1
            channel.last_seq = seq
        self._writer.add_message(
            channel_id=channel.id,
            log_time=receive_ns,
            data=payload,
            publish_time=stamp if stamp is not None else receive_ns,
            sequence=(seq or 0) & 0xFFFFFFFF,
        )
        channel.messages += 1
        self._messages += 1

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
