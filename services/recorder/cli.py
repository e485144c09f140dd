"""Record every message on bioimp/** into an MCAP file (opens in Foxglove), or describe one.

  bioimp record --out run.mcap [--keys 'bioimp/**'] [--duration-s S]
  bioimp record --info run.mcap

One MCAP channel per concrete key, JSON messages with the JSON Schema of their model attached.
Log time is the receive time; each message's own seq/stamp_ns stay in the payload. Messages
lost on the way (seq gaps per key) or refused by a full writer queue are counted, reported in
the 1 Hz status on bioimp/<robot>/status/recorder and stored in the file. SIGINT/SIGTERM close
the file cleanly.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from bioimp.runtime.cli import add_old_spelling, add_service_arguments


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # Not required by argparse: --out may come from BIOIMP_OUT (the settings then insist).
    what = parser.add_mutually_exclusive_group()
    what.add_argument("--out", type=Path, metavar="FILE.mcap", help="record into this file")
    what.add_argument(
        "--info",
        type=Path,
        metavar="FILE",
        help="print channels, counts, duration of a recording instead (a mode: no env variable)",
    )
    parser.add_argument(
        "--keys", help="Zenoh key expression to record (default 'bioimp/**': every robot)"
    )
    parser.add_argument(
        "--duration-s", type=float, metavar="S", help="stop after S seconds (default: until signal)"
    )
    add_old_spelling(parser, "--duration", "--duration-s", "S")
    parser.add_argument(
        "--queue-size",
        type=int,
        metavar="N",
        help="samples the writer may lag behind before new ones are dropped (default 200000)",
    )
    parser.add_argument(
        "--compression", choices=["zstd", "lz4", "none"], help="chunk compression (default zstd)"
    )
    add_service_arguments(parser)


def run(args: argparse.Namespace) -> int:
    if args.info is not None:
        from services.recorder.info import format_info, read_info

        if not args.info.is_file():
            print(f"bioimp record: no such file {args.info}", file=sys.stderr)
            return 2
        try:
            print(format_info(read_info(args.info)))
        except Exception as exc:  # a truncated or foreign file: say so, no traceback
            print(f"bioimp record: cannot read {args.info}: {exc}", file=sys.stderr)
            return 1
        return 0

    from bioimp.runtime.service import run_service
    from services.recorder.service import main
    from services.recorder.settings import RecorderSettings

    return run_service(RecorderSettings, args, main, "recorder")
