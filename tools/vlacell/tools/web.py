"""URLs the tools talk to: only a control plane's ``http://`` or ``https://``, never ``file:`` or another scheme;
and the cell's bearer token for the routes that need it (``VLACELL_HTTP_TOKEN_FILE`` or ``VLACELL_HTTP_TOKEN``,
the same variables the services read)."""

from __future__ import annotations

import os
from pathlib import Path
from urllib.parse import urlsplit

from vlacell.core.auth import read_token


def check_http_url(url: str) -> str:
    """``url`` if it is an absolute ``http://`` or ``https://`` URL with a host. Raises ``ValueError`` otherwise."""
    parts = urlsplit(url)
    if parts.scheme not in ("http", "https") or not parts.netloc:
        raise ValueError(f"{url!r} is not an http:// or https:// URL of a vlacell control plane")
    return url


def auth_headers() -> dict[str, str]:
    """``Authorization: Bearer <token>`` when the environment names the cell's token, else nothing. Raises
    :class:`~vlacell.core.auth.TokenError` for an unreadable token file."""
    path = os.environ.get("VLACELL_HTTP_TOKEN_FILE")
    token = read_token(os.environ.get("VLACELL_HTTP_TOKEN"), Path(path) if path else None)
    return {"authorization": f"Bearer {token}"} if token else {}
