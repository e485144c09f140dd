"""Export one JSON Schema file per message model (default: schemas/json/ in the source tree)."""

from __future__ import annotations

import argparse

from schemas.export import DEFAULT_DIR, export


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    exp = sub.add_parser("export", help="write <Model>.json files into DIR")
    exp.add_argument("dir", nargs="?", default=str(DEFAULT_DIR), help=f"default {DEFAULT_DIR}")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    for path in export(Path(args.dir)):
        print(path)
    return 0
