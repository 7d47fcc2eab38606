"""Structured logging for services: JSON lines or readable text on stderr, with service and cell fields.

Call :func:`configure_logging` once at process start (the service runtime and the CLI do). Loggers are the
standard library's; pass structured fields with ``extra={...}``: they become JSON keys (or ``k=v`` in text).
:class:`RateLimitedLog` keeps a flood of identical warnings (a misbehaving publisher) to one line a second.
"""

from __future__ import annotations

import json
import logging
import sys
import threading
import time
from typing import Any

from vlacell.core.settings import LogFormat

_STANDARD = set(logging.LogRecord("", 0, "", 0, "", (), None).__dict__) | {"message", "asctime"}


class _JsonFormatter(logging.Formatter):
    def __init__(self, static: dict[str, str]) -> None:
        super().__init__()
        self._static = static

    def format(self, record: logging.LogRecord) -> str:
        doc: dict[str, Any] = {
            "ts": round(record.created, 6),
            "level": record.levelname.lower(),
            "logger": record.name,
            "msg": record.getMessage(),
            **self._static,
        }
        doc.update({k: v for k, v in record.__dict__.items() if k not in _STANDARD})
        if record.exc_info:
            doc["exc"] = self.formatException(record.exc_info)
        return json.dumps(doc, default=str)


class _TextFormatter(logging.Formatter):
    def __init__(self, static: dict[str, str]) -> None:
        super().__init__("%(asctime)s %(levelname)-7s %(name)s: %(message)s")
        self._prefix = " ".join(f"{k}={v}" for k, v in static.items())

    def format(self, record: logging.LogRecord) -> str:
        line = super().format(record)
        extras = " ".join(f"{k}={v}" for k, v in record.__dict__.items() if k not in _STANDARD)
        return " ".join(part for part in (line, extras, f"[{self._prefix}]" if self._prefix else "") if part)


def configure_logging(level: str = "INFO", fmt: LogFormat = LogFormat.TEXT, **static: str) -> None:
    """Send all logging to stderr in ``fmt`` at ``level``; ``static`` fields (service, cell) go on every line."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_JsonFormatter(static) if fmt is LogFormat.JSON else _TextFormatter(static))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level)
    for noisy in ("uvicorn.access",):
        logging.getLogger(noisy).setLevel(max(logging.WARNING, root.level))


class RateLimitedLog:
    """Log at most one line per ``interval_s`` per key; the next line reports how many were suppressed.

    Thread-safe (called from Zenoh's delivery threads).
    """

    def __init__(self, logger: logging.Logger, interval_s: float = 1.0) -> None:
        self._logger = logger
        self._interval_s = interval_s
        self._lock = threading.Lock()
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def warning(self, limit_key: str, msg: str, **fields: Any) -> None:
        """Log ``msg`` at WARNING unless ``limit_key`` was logged less than ``interval_s`` ago."""
        self._log(logging.WARNING, limit_key, msg, fields)

    def error(self, limit_key: str, msg: str, **fields: Any) -> None:
        """Log ``msg`` at ERROR unless ``limit_key`` was logged less than ``interval_s`` ago."""
        self._log(logging.ERROR, limit_key, msg, fields)

    def _log(self, level: int, limit_key: str, msg: str, fields: dict[str, Any]) -> None:
        now = time.monotonic()
        with self._lock:
            if now - self._last.get(limit_key, -1e18) < self._interval_s:
                self._suppressed[limit_key] = self._suppressed.get(limit_key, 0) + 1
                return
            self._last[limit_key] = now
            suppressed = self._suppressed.pop(limit_key, 0)
        self._logger.log(level, msg, extra={**fields, "suppressed": suppressed} if suppressed else fields)
