"""Clocks. Logic takes a :class:`Clock` argument so tests (and the twin's simulated time) can drive time.

- ``now_ns()``: wall time, ns since the Unix epoch: message stamps.
- ``monotonic_ns()``: never jumps backwards: ages, timeouts, rates. On Linux CLOCK_MONOTONIC is shared by all
  processes of a host, so two local processes can compare their readings.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol


class Clock(Protocol):
    """Source of wall and monotonic time, in nanoseconds."""

    def now_ns(self) -> int:
        """Wall time, ns since the Unix epoch."""
        ...

    def monotonic_ns(self) -> int:
        """Monotonic time, ns from an arbitrary origin."""
        ...


class SystemClock:
    """The host's clocks (``time.time_ns`` / ``time.monotonic_ns``)."""

    def now_ns(self) -> int:
        return time.time_ns()

    def monotonic_ns(self) -> int:
        return time.monotonic_ns()


class ManualClock:
    """A clock that moves only when told to (tests, simulated time). Thread-safe.

    Wall time is ``epoch_ns`` plus the monotonic reading.
    """

    def __init__(self, start_ns: int = 0, epoch_ns: int = 1_700_000_000_000_000_000) -> None:
        self._lock = threading.Lock()
        self._mono_ns = start_ns
        self._epoch_ns = epoch_ns

    def now_ns(self) -> int:
        with self._lock:
            return self._epoch_ns + self._mono_ns

    def monotonic_ns(self) -> int:
        with self._lock:
            return self._mono_ns

    def advance(self, delta_ns: int) -> None:
        """Move time forward by ``delta_ns`` (>= 0). Raises ``ValueError`` for a negative step."""
        if delta_ns < 0:
            raise ValueError("a clock cannot go backwards")
        with self._lock:
            self._mono_ns += delta_ns


SYSTEM_CLOCK = SystemClock()
