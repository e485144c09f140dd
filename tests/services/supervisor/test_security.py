"""Where write tokens come from, and how one is recognised (no processes needed)."""

from __future__ import annotations

import re
import stat
from pathlib import Path

import pytest

from services.supervisor.security import TokenSet, is_loopback, load_tokens, parse_token_file
from services.supervisor.settings import SupervisorSettings

GOOD = "0123456789abcdef-token"


def test_first_start_generates_a_private_token_once(tmp_path: Path) -> None:
    settings = SupervisorSettings(state_dir=tmp_path / "state")

    first = load_tokens(settings)
    again = load_tokens(settings)

    path = tmp_path / "state" / "tokens"
    assert first.generated_at == path and again.generated_at is None
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert first.tokens == again.tokens and list(first.tokens) == ["operator"]
    assert len(first.tokens["operator"]) >= 32


def test_configured_tokens_win_and_nothing_is_generated(tmp_path: Path) -> None:
    token_file = tmp_path / "tokens.txt"
    token_file.write_text(f"# ops\nbob:{GOOD}-bob\n\n")
    settings = SupervisorSettings(
        state_dir=tmp_path / "state", tokens={"alice": GOOD}, token_file=token_file
    )

    tokens = load_tokens(settings)

    assert tokens.tokens == {"alice": GOOD, "bob": f"{GOOD}-bob"}
    assert not (tmp_path / "state" / "tokens").exists()


@pytest.mark.parametrize(
    ("bad_line", "says"),
    [
        ("no separator here-0123456789", "expected `name:token`"),
        ("bob:short", "at least 16"),
        ("b o b:0123456789abcdef", "token name 'b o b' must be"),
    ],
)
def test_bad_token_files_are_refused_with_the_line(
    tmp_path: Path, bad_line: str, says: str
) -> None:
    path = tmp_path / "tokens"
    # The bad line is line 3, after a comment and a good token: the message must say so.
    path.write_text(f"# ops\nalice:{GOOD}\n{bad_line}\n")
    with pytest.raises(ValueError, match=re.escape(f"{path}:3: ")) as refused:
        parse_token_file(path)
    assert says in str(refused.value)


def test_a_token_file_without_tokens_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "tokens"
    path.write_text("# only a comment\n\n")
    with pytest.raises(ValueError, match=re.escape(f"{path}: no tokens")):
        parse_token_file(path)


def test_settings_refuse_weak_tokens() -> None:
    with pytest.raises(ValueError, match="at least 16"):
        SupervisorSettings(tokens={"alice": "tiny"})


def test_identify_names_the_matching_token_only() -> None:
    tokens = TokenSet({"alice": GOOD, "bob": GOOD + "-b"})
    assert tokens.identify(GOOD) == "alice"
    assert tokens.identify(GOOD + "-b") == "bob"
    assert tokens.identify(GOOD[:-1]) is None
    assert tokens.identify("") is None


def test_loopback() -> None:
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("127.3.2.1")
    assert not is_loopback("10.0.0.5") and not is_loopback(None) and not is_loopback("host")
