"""Bearer tokens on the control planes: who may change anything over HTTP.

One token per cell, read from a file (``http_token_file``, e.g. a Docker secret) or the environment
(``VLACELL_HTTP_TOKEN``); never logged (a ``SecretStr``), compared in constant time (``hmac.compare_digest``).

What needs it, when a token is configured: every request that is not a read (any method but GET, HEAD, OPTIONS),
the reads a service names as protected (recording downloads), and WebSocket connections (the console's teleop;
the token in an ``Authorization`` header or, for a browser, the ``token`` query parameter). What never needs it:
``POST /estop`` (and the console's ``POST /api/estop``): stopping is everyone's right.

When it is required: a control plane that listens beyond loopback must have a token, or it refuses to start
(:func:`check_exposure`). On loopback without a token nothing is checked (a single-user development host).

Pure functions plus one ASGI middleware (:class:`BearerAuth`); no state but the token.
"""

from __future__ import annotations

import hmac
import ipaddress
import json
import re
from collections.abc import Awaitable, Callable, Iterable, MutableMapping
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs

#: paths anyone may POST to without a token (latching the e-stop)
OPEN_PATHS: frozenset[str] = frozenset({"/estop", "/api/estop"})
_READS = frozenset({"GET", "HEAD", "OPTIONS"})

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]


class TokenError(ValueError):
    """The token file is missing, unreadable or empty (the message names it)."""


def read_token(token: str | None, token_file: Path | None) -> str | None:
    """The configured token: the file's first line wins over the value; None when neither is set. Raises
    :class:`TokenError` for a file that cannot be read or is empty, or a token shorter than 16 characters."""
    if token_file is not None:
        try:
            text = token_file.read_text(encoding="utf-8")
        except OSError as exc:
            raise TokenError(f"cannot read the HTTP token file {token_file}: {exc.strerror or exc}") from exc
        lines = text.strip().splitlines()
        token = lines[0].strip() if lines else ""
        if not token:
            raise TokenError(f"the HTTP token file {token_file} is empty")
    if token is None:
        return None
    if len(token) < 16:
        raise TokenError(
            "the HTTP token is shorter than 16 characters: use a random one (vlacell security init)"
        )
    return token


def is_loopback_host(host: str) -> bool:
    """Whether an HTTP bind address is loopback only (``127.0.0.0/8``, ``::1``, ``localhost``)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def check_exposure(host: str, token: str | None) -> None:
    """Refuse a control plane beyond loopback without a token. Raises ``ValueError`` with the fix."""
    if token is None and not is_loopback_host(host):
        raise ValueError(
            f"the control plane would listen on {host} without a token: anyone on the network could move the "
            "arm, start episodes or reset the e-stop. Set http_token_file (VLACELL_HTTP_TOKEN_FILE, e.g. from "
            "`vlacell security init`) or VLACELL_HTTP_TOKEN, or listen on 127.0.0.1"
        )


def token_matches(presented: str | None, token: str) -> bool:
    """Constant-time comparison of a presented token with the configured one."""
    if presented is None:
        return False
    return hmac.compare_digest(presented.encode("utf-8"), token.encode("utf-8"))


def needs_token(method: str, path: str, protected_reads: Iterable[re.Pattern[str]] = ()) -> bool:
    """Whether a request must carry the token (see the module docstring)."""
    if method.upper() not in _READS:
        return path not in OPEN_PATHS
    return any(pattern.fullmatch(path) for pattern in protected_reads)


def presented_token(headers: Iterable[tuple[bytes, bytes]], query: bytes) -> str | None:
    """The token a request presents: ``Authorization: Bearer <token>``, else the ``token`` query parameter."""
    for name, value in headers:
        if name.lower() == b"authorization":
            scheme, _, credential = value.decode("latin-1").partition(" ")
            if scheme.lower() == "bearer" and credential.strip():
                return credential.strip()
    values = parse_qs(query.decode("latin-1")).get("token")
    return values[0] if values else None


class BearerAuth:
    """ASGI middleware: 401 (HTTP) or close code 4401 (WebSocket) for a request that needs the token and does not
    present it. ``token`` None lets everything through."""

    def __init__(self, app: ASGIApp, token: str | None, protected_reads: Iterable[str] = ()) -> None:
        self.app = app
        self.token = token
        self.protected = tuple(re.compile(p) for p in protected_reads)
        self.refused = 0

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if self.token is None or scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        path = scope.get("path", "")
        method = "WEBSOCKET" if scope["type"] == "websocket" else scope.get("method", "GET")
        if not needs_token(method, path, self.protected):
            await self.app(scope, receive, send)
            return
        if token_matches(
            presented_token(scope.get("headers", []), scope.get("query_string", b"")), self.token
        ):
            await self.app(scope, receive, send)
            return
        self.refused += 1
        if scope["type"] == "websocket":
            await receive()  # the connect event
            await send({"type": "websocket.close", "code": 4401, "reason": "a bearer token is required"})
            return
        body = json.dumps({"detail": "a bearer token is required: Authorization: Bearer <token>"}).encode()
        await send({"type": "http.response.start", "status": 401,
                    "headers": [(b"content-type", b"application/json"), (b"www-authenticate", b"Bearer")]})  # fmt: skip
        await send({"type": "http.response.body", "body": body})
