"""The cell's time on every service: the twin's simulated clock, followed from the bus (like ROS ``use_sim_time``).

With the twin, the cell runs on its simulated time: frames, robot states and chunks are stamped with it, and
every staleness check, freshness bound and time limit has to be judged against it too, or a twin that falls
below real time (a loaded machine, large cameras) makes every frame look stale. The twin's robot service
publishes its time on ``cell.clock`` (:class:`~vlacell.contracts.messages.ClockTick`) on every control tick;
:class:`CellClock` follows it. The cell's time then passes faster or slower than the wall clock, and stands
still while the twin waits for the policy (lockstep), and the cell behaves the same at any real-time factor.

Readings: ``now_ns()`` and ``monotonic_ns()`` are both the newest cell time received (ns since the Unix epoch;
the twin starts at the host's time and never goes backwards). Before the first tick they read the host's wall
clock, so a service can start before the twin, and a cell without a twin (a real robot publishes no
``cell.clock``) runs on the host's time throughout (``clock=auto``, the default). ``sleep(s)`` waits until the
cell's time has advanced by ``s``.

For stamps (when a frame set went out, when an inference ran), :meth:`CellClock.stamp_ns` reads finer: the newest
cell time plus the host time since its tick arrived (scaled by the real-time factor, at most one tick interval,
none while the time is held), so a stage of a few milliseconds is not rounded to the twin's 8 ms tick.
Scheduling and staleness keep to ``now_ns()``. :func:`stamp_now_ns` reads either kind of clock so.

Threading: :meth:`advance` may be called from any thread (the bus delivers on Zenoh's threads); sleepers live
on one asyncio loop and are woken through ``call_soon_threadsafe``, at most one wake-up pending at a time.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import threading
import time
from collections.abc import Callable

from vlacell.core.clock import Clock, SystemClock


class CellClock:
    """See the module docstring. ``fallback`` is read until the first tick (the host's clock by default)."""

    def __init__(
        self,
        fallback: Clock | None = None,
        *,
        required: bool = True,
        host_monotonic_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        """``required``: readiness needs ticks (``clock=cell``); otherwise (``clock=auto``) a cell without a twin
        simply runs on ``fallback``. ``host_monotonic_ns``: the host's monotonic clock (when ticks arrive, and
        :meth:`stamp_ns`'s reading between them; tests pass a fake)."""
        self._host_ns = host_monotonic_ns
        self._fallback: Clock = fallback if fallback is not None else SystemClock()
        self.required = required
        self._lock = threading.Lock()
        self._now_ns: int | None = None
        self._last_tick_wall_ns: int | None = None
        self._real_time_factor = 0.0
        self._paused = False
        self._ticks = 0
        self._tick_interval_ns = 0  # between the last two cell times received (0 until two arrived)
        self._sleepers: list[tuple[int, int, asyncio.Future[None]]] = []
        self._ids = itertools.count()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._wake_pending = False

    # -- readings ---------------------------------------------------------------------------------------

    @property
    def started(self) -> bool:
        """Whether a tick has arrived (before that, readings are the fallback clock's)."""
        return self._now_ns is not None

    def now_ns(self) -> int:
        now = self._now_ns
        return self._fallback.now_ns() if now is None else now

    def monotonic_ns(self) -> int:
        return self.now_ns()

    def stamp_ns(self) -> int:
        """The cell's time for a stamp (ns): :meth:`now_ns` plus the host time since that tick arrived, times the
        real-time factor (1 until one is reported), at most one tick interval (the next tick would have said
        more) and nothing while the twin holds the time. Before the first tick: the fallback clock's."""
        with self._lock:
            now, arrived, interval = self._now_ns, self._last_tick_wall_ns, self._tick_interval_ns
            rtf, paused = self._real_time_factor, self._paused
        if now is None or arrived is None:
            return self._fallback.now_ns()
        if paused or interval <= 0:
            return now
        elapsed_ns = (self._host_ns() - arrived) * (rtf if rtf > 0 else 1.0)
        return now + min(round(elapsed_ns), interval)

    @property
    def real_time_factor(self) -> float:
        """The twin's last reported simulated seconds per wall second."""
        return self._real_time_factor

    @property
    def paused(self) -> bool:
        """Whether the twin last reported holding time still (lockstep)."""
        return self._paused

    @property
    def ticks(self) -> int:
        return self._ticks

    def wall_ns_since_tick(self) -> int | None:
        """Host nanoseconds since the last tick arrived (None before the first)."""
        last = self._last_tick_wall_ns
        return None if last is None else self._host_ns() - last

    # -- following ---------------------------------------------------------------------------------------

    def advance(self, stamp_ns: int, *, real_time_factor: float = 0.0, paused: bool = False) -> None:
        """The cell's time is now ``stamp_ns`` (an older stamp is ignored: the clock never goes back). Any
        thread."""
        with self._lock:
            self._ticks += 1
            self._last_tick_wall_ns = self._host_ns()
            self._real_time_factor = real_time_factor
            self._paused = paused
            if self._now_ns is not None and stamp_ns <= self._now_ns:
                return
            if self._now_ns is not None:
                self._tick_interval_ns = stamp_ns - self._now_ns
            self._now_ns = stamp_ns
            due = bool(self._sleepers) and self._sleepers[0][0] <= stamp_ns
            wake = due and not self._wake_pending
            if wake:
                self._wake_pending = True
            loop = self._loop
        if wake and loop is not None:
            try:
                loop.call_soon_threadsafe(self._wake)
            except RuntimeError:  # the loop is closed: no sleeper is left to wake
                with self._lock:
                    self._wake_pending = False

    def _wake(self) -> None:
        with self._lock:
            self._wake_pending = False
            now = self._now_ns
            due: list[asyncio.Future[None]] = []
            while self._sleepers and now is not None and self._sleepers[0][0] <= now:
                due.append(heapq.heappop(self._sleepers)[2])
        for future in due:
            if not future.done():
                future.set_result(None)

    async def sleep(self, seconds: float) -> None:
        """Wait until the cell's time has advanced by ``seconds``. Before the first tick, the fallback clock's
        time counts (so a service waits in wall time for a twin that is not there yet)."""
        await self.sleep_until(self.now_ns() + round(max(0.0, seconds) * 1e9))

    async def sleep_until(self, stamp_ns: int) -> None:
        """Wait until the cell's time reaches ``stamp_ns`` (returns at once if it has). Before the first tick,
        the fallback clock's time counts (checked every 20 ms of it, so a first tick takes over)."""
        while not self.started:
            remaining_s = (stamp_ns - self._fallback.now_ns()) / 1e9
            if remaining_s <= 0:
                return
            await self._fallback.sleep(min(remaining_s, 0.02))
        loop = asyncio.get_running_loop()
        with self._lock:
            self._loop = loop
            if self._now_ns is not None and self._now_ns >= stamp_ns:
                return
            future: asyncio.Future[None] = loop.create_future()
            heapq.heappush(self._sleepers, (stamp_ns, next(self._ids), future))
        try:
            await future
        finally:
            if not future.done():
                future.cancel()
            with self._lock:
                self._sleepers = [s for s in self._sleepers if s[2] is not future]
                heapq.heapify(self._sleepers)


def stamp_now_ns(clock: Clock) -> int:
    """A stamp of now on ``clock``: :meth:`CellClock.stamp_ns` on the cell's clock, ``now_ns()`` on any other."""
    return clock.stamp_ns() if isinstance(clock, CellClock) else clock.now_ns()
