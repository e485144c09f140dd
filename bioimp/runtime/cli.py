"""Options every service shares, and building settings from parsed arguments."""

from __future__ import annotations

import argparse
import os
import sys
from typing import TypeVar, get_args

from pydantic import ValidationError
from pydantic_settings import BaseSettings

from bioimp.runtime.settings import LogLevel, SessionMode

T = TypeVar("T", bound=BaseSettings)


def add_service_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("connectivity (env: BIOIMP_ROBOT, BIOIMP_CONNECT, ...)")
    group.add_argument("--robot", help="robot id, one key chunk (default baxter-left)")
    group.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="Zenoh endpoint to connect to, repeatable (default tcp/127.0.0.1:7447)",
    )
    group.add_argument(
        "--listen", action="append", metavar="ENDPOINT", help="Zenoh endpoint to listen on"
    )
    group.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 config file")
    group.add_argument(
        "--mode", choices=get_args(SessionMode), help="Zenoh session mode (default client)"
    )
    group.add_argument("--log-level", choices=get_args(LogLevel), help="default info")


def add_old_spelling(parser: argparse.ArgumentParser, old: str, new: str, metavar: str) -> None:
    """The flag a setting had before its unit joined its name: still taken (the settings'
    ``renamed`` maps it and warns once)."""
    parser.add_argument(
        old, type=float, metavar=metavar, help=f"deprecated spelling of {new} (warns)"
    )


def settings_from_args(cls: type[T], args: argparse.Namespace, **overrides: object) -> T:
    """CLI values (those given) override BIOIMP_* env; exit 2 with a readable error if invalid.

    Options must default to None (booleans too: ``store_true`` with ``default=None``), so
    that an option not given leaves the environment's value, then the field's default."""
    known = {*cls.model_fields, *getattr(cls, "renamed", {})}  # old spellings warn, then map
    given = {
        name: value for name, value in vars(args).items() if name in known and value is not None
    }
    given.update({k: v for k, v in overrides.items() if v is not None})
    try:
        return cls(**given)
    except ValidationError as exc:
        lines = [
            f"  --{'-'.join(str(p) for p in e['loc']).replace('_', '-')} "
            f"(BIOIMP_{str(e['loc'][0]).upper()}): {e['msg']}"
            for e in exc.errors()
        ]
        print(f"bioimp {args.command}: invalid settings:\n" + "\n".join(lines), file=sys.stderr)
        raise SystemExit(2) from None


def keep_env_to_self(cls: type[BaseSettings]) -> None:
    """Unset the BIOIMP_* variables of a launching command's own options: the services it
    starts get what they need as flags and must not read, e.g., `soak`'s BIOIMP_DURATION_S as
    their own --duration-s."""
    names = {*cls.model_fields, *getattr(cls, "renamed", {})}
    own = {f"bioimp_{name}" for name in names}  # pydantic-settings ignores case
    for key in [key for key in os.environ if key.lower() in own]:
        del os.environ[key]
