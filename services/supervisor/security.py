"""Write tokens: where they come from, and checking one in constant time."""

from __future__ import annotations

import hmac
import logging
import os
import secrets
import stat
from dataclasses import dataclass
from ipaddress import ip_address
from pathlib import Path

from services.supervisor.settings import SupervisorSettings, check_token

log = logging.getLogger("bioimp.supervisor.security")
GENERATED_TOKEN_FILE = "tokens"
GENERATED_TOKEN_NAME = "operator"


@dataclass(frozen=True, slots=True)
class TokenSet:
    tokens: dict[str, str]
    generated_at: Path | None = None
    """Set when this start generated a token (the operator must be told where it is)."""

    def identify(self, presented: str) -> str | None:
        """The name of the token ``presented`` matches, comparing against every token in full."""
        found: str | None = None
        given = presented.encode()
        for name, token in self.tokens.items():
            if hmac.compare_digest(given, token.encode()):
                found = name
        return found


def parse_token_file(path: Path) -> dict[str, str]:
    """``name:token`` per line; blank lines and ``#`` comments skipped."""
    tokens: dict[str, str] = {}
    for number, raw in enumerate(path.read_text().splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        name, sep, token = line.partition(":")
        if not sep:
            raise ValueError(f"{path}:{number}: expected `name:token`")
        name, token = name.strip(), token.strip()
        try:
            check_token(name, token)
        except ValueError as exc:
            raise ValueError(f"{path}:{number}: {exc}") from None
        tokens[name] = token
    if not tokens:
        raise ValueError(f"{path}: no tokens")
    mode = path.stat().st_mode
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        log.warning(
            "token file %s is readable by others (mode %o): chmod 600 it", path, mode & 0o777
        )
    return tokens


def load_tokens(settings: SupervisorSettings) -> TokenSet:
    """Tokens from settings and the token file; else the state dir's, generated on first start."""
    tokens = dict(settings.tokens)
    if settings.token_file is not None:
        tokens.update(parse_token_file(settings.token_file))
    if tokens:
        return TokenSet(tokens)
    path = settings.state_dir / GENERATED_TOKEN_FILE
    if path.exists():
        return TokenSet(parse_token_file(path))
    settings.state_dir.mkdir(parents=True, exist_ok=True)
    token = secrets.token_urlsafe(32)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(
            "# bioimp supervisor write tokens, one name:token per line (generated)\n"
            f"{GENERATED_TOKEN_NAME}:{token}\n"
        )
    return TokenSet({GENERATED_TOKEN_NAME: token}, generated_at=path)


def is_loopback(host: str | None) -> bool:
    if host is None:
        return False
    try:
        return ip_address(host).is_loopback
    except ValueError:
        return False
