"""Where tokens come from, their roles, how one is recognised, and rotation by rewriting the
token file (no processes needed)."""

from __future__ import annotations

import os
import re
import stat
from pathlib import Path

import pytest

from schemas.access import ROLES, allows
from services.supervisor.security import (
    Entry,
    Holder,
    TokenSet,
    is_loopback,
    load_tokens,
    parse_token_file,
)
from services.supervisor.settings import SupervisorSettings

GOOD = "0123456789abcdef-token"


def names(tokens: TokenSet) -> dict[str, str]:
    return {h.name: h.role for h in tokens.holders()}


def test_first_start_generates_a_private_operator_token_once(tmp_path: Path) -> None:
    settings = SupervisorSettings(state_dir=tmp_path / "state")

    first = load_tokens(settings)
    again = load_tokens(settings)

    path = tmp_path / "state" / "tokens"
    assert first.generated_at == path and again.generated_at is None
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert names(first) == names(again) == {"operator": "operator"}
    token = path.read_text().split()[-1].split(":", 1)[1]
    assert len(token) >= 32 and again.identify(token) == first.identify(token)


def test_configured_tokens_win_and_nothing_is_generated(tmp_path: Path) -> None:
    token_file = tmp_path / "tokens.txt"
    token_file.write_text(f"# ops\nbob:{GOOD}-bob\ncarol:viewer:{GOOD}-carol\n\n")
    settings = SupervisorSettings(
        state_dir=tmp_path / "state",
        tokens={"alice": GOOD, "dave": {"token": f"{GOOD}-dave", "role": "admin"}},
        token_file=token_file,
    )

    tokens = load_tokens(settings)

    assert names(tokens) == {
        "alice": "operator",
        "dave": "admin",
        "bob": "operator",
        "carol": "viewer",
    }
    assert tokens.identify(f"{GOOD}-carol") == Holder("carol", "viewer", str(token_file))
    assert not (tmp_path / "state" / "tokens").exists()


@pytest.mark.parametrize(
    ("bad_line", "says"),
    [
        ("no separator here-0123456789", "expected `name:token`"),
        ("bob:short", "at least 16"),
        ("b o b:0123456789abcdef", "token name 'b o b' must be"),
        (f"bob:root:{GOOD}", "role one of viewer, operator, admin"),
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


def test_settings_refuse_weak_tokens_and_unknown_roles() -> None:
    with pytest.raises(ValueError, match="at least 16"):
        SupervisorSettings(tokens={"alice": "tiny"})
    with pytest.raises(ValueError, match="role"):
        SupervisorSettings(tokens={"alice": {"token": GOOD, "role": "root"}})


def test_identify_names_the_matching_token_only() -> None:
    alice, bob = Holder("alice", "operator", "settings"), Holder("bob", "viewer", "settings")
    tokens = TokenSet([Entry(alice, GOOD), Entry(bob, GOOD + "-b")])
    assert tokens.identify(GOOD) == alice
    assert tokens.identify(GOOD + "-b") == bob
    assert tokens.identify(GOOD[:-1]) is None
    assert tokens.identify("") is None


def test_rewriting_the_token_file_rotates_without_a_restart(tmp_path: Path) -> None:
    path = tmp_path / "tokens"
    path.write_text(f"alice:{GOOD}\n")
    path.chmod(0o600)
    tokens = load_tokens(SupervisorSettings(state_dir=tmp_path, token_file=path))
    assert tokens.identify(GOOD) is not None

    # A new file replaces the old one (as an editor or `mv` does): the old token is gone.
    new = tmp_path / "tokens.new"
    new.write_text(f"alice:{GOOD}-rotated\nbob:admin:{GOOD}-bob\n")
    new.chmod(0o600)
    os.replace(new, path)
    assert tokens.identify(GOOD) is None
    assert tokens.identify(f"{GOOD}-rotated") == Holder("alice", "operator", str(path))
    assert tokens.identify(f"{GOOD}-bob") == Holder("bob", "admin", str(path))

    # A rewrite that does not parse leaves the tokens in force; the fixed file is taken.
    path.write_text("alice has no token\n")
    assert tokens.identify(f"{GOOD}-rotated") is not None
    path.write_text(f"carol:viewer:{GOOD}-carol\n")
    assert tokens.identify(f"{GOOD}-rotated") is None
    assert tokens.identify(f"{GOOD}-carol") == Holder("carol", "viewer", str(path))


def test_each_role_includes_the_ones_before_it() -> None:
    assert [[allows(r, needed) for needed in ROLES] for r in ROLES] == [
        [True, False, False],
        [True, True, False],
        [True, True, True],
    ]


def test_loopback() -> None:
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("127.3.2.1")
    assert not is_loopback("10.0.0.5") and not is_loopback(None) and not is_loopback("host")
