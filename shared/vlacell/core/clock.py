"""Clocks. Logic takes a :class:`Clock` argument so tests (and the twin's simulated time) can drive time.

- ``now_ns()``: wall time, ns since the Unix epoch: message stamps.
- ``monotonic_ns()``: never jumps backwards: ages, timeouts, rates. On Linux CLOCK_MONOTONIC is shared by all
  processes of a host, so two local processes can compare their readings.
- ``sleep(seconds)`` (a coroutine, event loop only): wait until that much of *this clock's* time has passed.

:class:`SystemClock` is the host's; :class:`ManualClock` moves when a test says so;
:class:`~vlacell.core.cellclock.CellClock` follows the cell's clock on the bus (the twin's simulated time).
"""

from __future__ import annotations

import asyncio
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

    async def sleep(self, seconds: float) -> None:
        """Wait (on the event loop) until ``seconds`` of this clock's monotonic time have passed."""
        ...


class SystemClock:
    """The host's clocks (``time.time_ns`` / ``time.monotonic_ns``)."""

    def now_ns(self) -> int:
        return time.time_ns()

    def monotonic_ns(self) -> int:
        return time.monotonic_ns()

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(max(0.0, seconds))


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

    async def sleep(self, seconds: float) -> None:
        """Wait until the clock has been advanced by ``seconds`` (polls every millisecond of wall time)."""
        target = self.monotonic_ns() + round(seconds * 1e9)
        while self.monotonic_ns() < target:  # noqa: ASYNC110 - advanced from any thread, without a loop
            await asyncio.sleep(0.001)

    def advance(self, delta_ns: int) -> None:
        """Move time forward by ``delta_ns`` (>= 0). Raises ``ValueError`` for a negative step."""
        if delta_ns < 0:
            raise ValueError("a clock cannot go backwards")
        with self._lock:
            self._mono_ns += delta_ns


SYSTEM_CLOCK = SystemClock()
