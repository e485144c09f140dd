"""Tokens with roles: where they come from, checking one in constant time, and re-reading the
token file when it changes (rotation without a restart)."""

from __future__ import annotations

import hmac
import logging
import os
import secrets
import stat
import threading
from dataclasses import dataclass
from ipaddress import ip_address
from pathlib import Path
from typing import cast

from schemas.access import DEFAULT_ROLE, ROLES, Role
from services.supervisor.settings import SupervisorSettings, check_token

log = logging.getLogger("bioimp.supervisor.security")
GENERATED_TOKEN_FILE = "tokens"
GENERATED_TOKEN_NAME = "operator"


@dataclass(frozen=True, slots=True)
class Holder:
    """Who presented a token: its name (what the audit log records) and its role."""

    name: str
    role: Role
    source: str  # "settings" or the token file's path


@dataclass(frozen=True, slots=True)
class Entry:
    holder: Holder
    token: str


def parse_token_file(path: Path) -> list[Entry]:
    """``name:token`` (role operator) or ``name:role:token`` per line; blank lines and ``#``
    comments skipped."""
    entries: list[Entry] = []
    for number, raw in enumerate(path.read_text().splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        parts = [p.strip() for p in line.split(":")]
        role: Role = DEFAULT_ROLE
        if len(parts) == 2:
            name, token = parts
        elif len(parts) == 3 and parts[1] in ROLES:
            name, role, token = parts[0], cast(Role, parts[1]), parts[2]
        else:
            raise ValueError(f"{path}:{number}: expected `name:token` or `name:role:token`, "
                             f"role one of {', '.join(ROLES)}")  # fmt: skip
        try:
            check_token(name, token)
        except ValueError as exc:
            raise ValueError(f"{path}:{number}: {exc}") from None
        entries.append(Entry(Holder(name, role, str(path)), token))
    if not entries:
        raise ValueError(f"{path}: no tokens")
    mode = path.stat().st_mode
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        log.warning(
            "token file %s is readable by others (mode %o): chmod 600 it", path, mode & 0o777
        )
    return entries


def _signature(path: Path) -> tuple[int, int, int] | None:
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    return (st.st_ino, st.st_size, st.st_mtime_ns)


class TokenSet:
    """The tokens in force: those of the settings, and those of the token file, re-read when
    the file changes (checked on each use: one stat). A file that no longer parses leaves the
    previous tokens in force and is logged; fix it and it is taken at the next request."""

    def __init__(
        self,
        fixed: list[Entry],
        path: Path | None = None,
        generated_at: Path | None = None,
    ) -> None:
        self._fixed = fixed
        self.path = path
        self.generated_at = generated_at
        """Set when this start generated a token (the operator must be told where it is)."""
        self._lock = threading.Lock()
        self._from_file: list[Entry] = []
        self._seen: tuple[int, int, int] | None = None
        if path is not None:
            self._from_file = parse_token_file(path)
            self._seen = _signature(path)

    def _entries(self) -> list[Entry]:
        if self.path is None:
            return self._fixed
        signature = _signature(self.path)
        with self._lock:
            if signature != self._seen:
                self._seen = signature
                try:
                    self._from_file = parse_token_file(self.path)
                    log.info("token file %s re-read: %d token(s)", self.path, len(self._from_file))
                except (OSError, ValueError) as exc:
                    log.error(
                        "token file %s not taken, the previous tokens stay: %s", self.path, exc
                    )
            return [*self._fixed, *self._from_file]

    def identify(self, presented: str) -> Holder | None:
        """The holder of the token ``presented`` matches, comparing against every token in full."""
        found: Holder | None = None
        given = presented.encode()
        for entry in self._entries():
            if hmac.compare_digest(given, entry.token.encode()):
                found = entry.holder
        return found

    def holders(self) -> list[Holder]:
        return [entry.holder for entry in self._entries()]


def load_tokens(settings: SupervisorSettings) -> TokenSet:
    """Tokens from settings and the token file; else the state dir's, generated on first start
    (one operator token), and re-read like a token file."""
    fixed = [
        Entry(Holder(name, spec.role, "settings"), spec.token)
        for name, spec in settings.tokens.items()
    ]
    if settings.token_file is not None:
        return TokenSet(fixed, settings.token_file)
    if fixed:
        return TokenSet(fixed)
    path = settings.state_dir / GENERATED_TOKEN_FILE
    if path.exists():
        return TokenSet([], path)
    settings.state_dir.mkdir(parents=True, exist_ok=True)
    token = secrets.token_urlsafe(32)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(
            "# bioimp supervisor tokens, one name:token (role operator) or name:role:token\n"
            "# per line (roles: viewer, operator, admin); re-read when this file changes\n"
            f"{GENERATED_TOKEN_NAME}:{token}\n"
        )
    return TokenSet([], path, generated_at=path)


def is_loopback(host: str | None) -> bool:
    if host is None:
        return False
    try:
        return ip_address(host).is_loopback
    except ValueError:
        return False
