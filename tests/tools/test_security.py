"""``vlacell security init``: a random token, private to its owner, never overwritten by accident."""

from __future__ import annotations

import stat
from pathlib import Path

from vlacell.core.auth import read_token
from vlacell.tools.security import main


def test_init_writes_a_private_random_token_and_rotate_replaces_it(tmp_path: Path) -> None:
    secrets_dir = tmp_path / "secrets"
    assert main(["init", str(secrets_dir)]) == 0
    path = secrets_dir / "http_token"
    token = read_token(None, path)
    assert token is not None and len(token) >= 40
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert main(["init", str(secrets_dir)]) == 1, "an existing token is never overwritten by accident"
    assert read_token(None, path) == token
    assert main(["init", str(secrets_dir), "--rotate"]) == 0
    assert read_token(None, path) != token
    assert not list(secrets_dir.glob("*.tmp"))
