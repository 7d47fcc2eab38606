"""URLs the tools talk to: only a control plane's ``http://`` or ``https://``, never ``file:`` or another scheme."""

from __future__ import annotations

from urllib.parse import urlsplit


def check_http_url(url: str) -> str:
    """``url`` if it is an absolute ``http://`` or ``https://`` URL with a host. Raises ``ValueError`` otherwise."""
    parts = urlsplit(url)
    if parts.scheme not in ("http", "https") or not parts.netloc:
        raise ValueError(f"{url!r} is not an http:// or https:// URL of a vlacell control plane")
    return url
