"""``bioimp record --info FILE``: channels, counts, duration and losses of a recording."""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from mcap.reader import NonSeekingReader, make_reader

from services.recorder.mcap_sink import METADATA_NAME


@dataclass(frozen=True, slots=True)
class ChannelInfo:
    topic: str
    schema: str
    message_encoding: str
    messages: int


@dataclass(frozen=True, slots=True)
class FileInfo:
    path: Path
    size: int
    messages: int
    start_ns: int
    end_ns: int
    channels: list[ChannelInfo]
    recorder: dict[str, str]
    complete: bool
    """False when the file has no summary (the recorder was killed): counts come from a scan."""

    @property
    def duration_s(self) -> float:
        return max(0, self.end_ns - self.start_ns) / 1e9


def read_info(path: Path) -> FileInfo:
    with path.open("rb") as stream:
        reader = make_reader(stream)
        try:
            summary = reader.get_summary()
        except Exception:  # no footer: the writer was killed mid-file
            summary = None
        recorder: dict[str, str] = {}
        if summary is not None and summary.statistics is not None:
            stats = summary.statistics
            counts = dict(stats.channel_message_counts)
            channels, schemas = summary.channels, summary.schemas
            start, end, total = (
                stats.message_start_time,
                stats.message_end_time,
                stats.message_count,
            )
            for metadata in reader.iter_metadata():
                if metadata.name == METADATA_NAME:
                    recorder = dict(metadata.metadata)
            complete = True
        else:  # no summary: scan what was written
            stream.seek(0)
            scanned: Counter[int] = Counter()
            times: list[int] = []
            channels, schemas = {}, {}
            try:
                for schema, channel, message in NonSeekingReader(stream).iter_messages(
                    log_time_order=False
                ):
                    channels[channel.id] = channel
                    if schema is not None:
                        schemas[schema.id] = schema
                    scanned[channel.id] += 1
                    times.append(message.log_time)
            except Exception:  # noqa: S110 - a killed writer leaves a torn last record
                pass
            counts = dict(scanned)
            start, end, total = min(times, default=0), max(times, default=0), len(times)
            complete = False
    rows = [
        ChannelInfo(
            topic=channel.topic,
            schema=schemas[channel.schema_id].name if channel.schema_id in schemas else "",
            message_encoding=channel.message_encoding,
            messages=counts.get(channel_id, 0),
        )
        for channel_id, channel in channels.items()
    ]
    rows.sort(key=lambda row: row.topic)
    return FileInfo(path, path.stat().st_size, total, start, end, rows, recorder, complete)


def format_info(info: FileInfo) -> str:
    duration = info.duration_s
    lines = [
        f"file:      {info.path} ({info.size / 1e6:.1f} MB)"
        + ("" if info.complete else "  [no summary: recorder did not close it; counts scanned]"),
        f"messages:  {info.messages}",
        f"duration:  {duration:.3f} s",
        f"channels:  {len(info.channels)}",
    ]
    width = max((len(row.topic) for row in info.channels), default=5)
    lines.append(f"  {'topic':<{width}}  {'schema':<18} {'messages':>9} {'rate Hz':>9}")
    for row in info.channels:
        rate = row.messages / duration if duration > 0 else 0.0
        schema = row.schema or f"({row.message_encoding}, no schema)"
        lines.append(f"  {row.topic:<{width}}  {schema:<18} {row.messages:>9} {rate:>9.1f}")
    if info.recorder:
        rec = info.recorder
        gaps = json.loads(rec.get("seq_gaps_by_key", "{}") or "{}")
        lines.append(
            f"losses:    queue overflows {rec.get('queue_overflows', '?')}, "
            f"seq gaps {rec.get('seq_gaps', '?')}, "
            f"publisher restarts {rec.get('publisher_restarts', '?')}"
        )
        for key, count in sorted(gaps.items()):
            lines.append(f"  {key}: {count} missing")
    return "\n".join(lines)
