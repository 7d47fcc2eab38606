"""``vlacell security init DIR``: the cell's credentials, made on this machine.

    vlacell security init deploy/secrets          # DIR/http_token (mode 0600); refuses to overwrite
    vlacell security init deploy/secrets --rotate # a new token (restart the cell to use it)

``http_token``: the bearer token of every control plane (32 random bytes, URL-safe base64), for
``VLACELL_HTTP_TOKEN_FILE``; the compose files mount it as a Docker secret. Exit status: 0 written, 1 when it
exists (without ``--rotate``) or cannot be written, 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import os
import secrets
from collections.abc import Sequence
from pathlib import Path

from vlacell.tools.cli import say

TOKEN_FILE = "http_token"


def write_token(directory: Path, *, rotate: bool = False) -> Path:
    """Write a new random token to ``directory/http_token`` (created with mode 0600, never world-readable).
    Raises ``FileExistsError`` when one exists and ``rotate`` is false, ``OSError`` when it cannot be written."""
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / TOKEN_FILE
    if path.exists() and not rotate:
        raise FileExistsError(f"{path} exists (--rotate replaces it)")
    tmp = path.with_suffix(".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as out:
        out.write(secrets.token_urlsafe(32) + "\n")
    tmp.replace(path)
    return path


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point (see the module docstring)."""
    parser = argparse.ArgumentParser(prog="vlacell security", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    init = sub.add_parser("init", help="write the cell's credentials into DIR")
    init.add_argument("directory", type=Path)
    init.add_argument("--rotate", action="store_true", help="replace existing credentials")
    args = parser.parse_args(argv)
    try:
        path = write_token(args.directory, rotate=args.rotate)
    except (FileExistsError, OSError) as exc:
        say(f"error: {exc}", err=True)
        return 1
    say(f"wrote {path} (mode 0600): set VLACELL_HTTP_TOKEN_FILE={path} for the cell and its tools")
    return 0
