"""The service runtime: a :class:`Service`'s logic + its Zenoh bus + a FastAPI control plane on one loop.

A service implements :class:`Service` (start, stop, readiness checks, extra metrics); the runtime owns
everything else: opening and closing the bus and background tasks (a crashed task makes the service unready
and is logged, never lost). The HTTP control plane and the process entry point live one module up, in
:mod:`vlacell.core.http` (``/healthz``, ``/readyz``, ``/metrics``, the service's own routes, signals).
"""

from __future__ import annotations

import asyncio
import contextlib
import inspect
import logging
import time
from collections import deque
from collections.abc import AsyncIterator, Awaitable, Callable, Coroutine
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, ClassVar

from vlacell.contracts.messages import ClockTick, Message
from vlacell.contracts.topics import CELL_CLOCK
from vlacell.core.bus import Bus, Subscription
from vlacell.core.cellclock import CellClock
from vlacell.core.clock import SYSTEM_CLOCK, Clock
from vlacell.core.logs import RateLimitedLog
from vlacell.core.metrics import Metric
from vlacell.core.settings import ServiceSettings
from vlacell.core.transport import Transport

log = logging.getLogger(__name__)

#: a consume task whose handler fails this often ...
HANDLER_FAILURES = 5
#: ... within this many host seconds makes the service unready
HANDLER_WINDOW_S = 10.0


@dataclass(frozen=True)
class Check:
    """One readiness condition: its name, whether it holds, and a human-readable detail."""

    name: str
    ok: bool
    detail: str = ""


def freshness(sub: Subscription[Any], max_age_ms: float, now_monotonic_ns: int) -> Check:
    """Readiness check: the subscription received a valid message within ``max_age_ms``."""
    age = sub.age_ns(now_monotonic_ns)
    name = f"input {sub.topic.name}"
    if age is None:
        return Check(name, False, "no message received yet")
    age_ms = age / 1e6
    if age_ms > max_age_ms:
        return Check(name, False, f"stale: last message {age_ms:.0f} ms ago (bound {max_age_ms:.0f} ms)")
    return Check(name, True, f"last message {age_ms:.0f} ms ago")


class Service:
    """Base of a service's logic. Subclasses set ``name`` and override what they need.

    Construction takes the service's collaborators (settings, backends); :meth:`start` gets the running
    :class:`ServiceRuntime` (bus, clock, task spawning). All methods run on the event loop.
    """

    name: ClassVar[str] = ""
    #: GET paths (regular expressions) that need the bearer token like a mutating route (recording downloads)
    protected_reads: ClassVar[tuple[str, ...]] = ()

    async def start(self, runtime: ServiceRuntime) -> None:
        """Declare publishers and subscriptions, spawn background tasks. Raising aborts start-up."""

    async def stop(self) -> None:
        """Release resources (the runtime then cancels remaining tasks and closes the bus)."""

    def checks(self, now_monotonic_ns: int) -> list[Check]:
        """Readiness conditions beyond "bus connected" (e.g. :func:`freshness` of required inputs)."""
        return []

    def metrics(self) -> list[Metric]:
        """Extra metric families for ``/metrics``."""
        return []


class StartupError(RuntimeError):
    """A service cannot start for a reason its user can fix (a missing checkpoint, a mapping that does not fit);
    the message says what and how. Logged as one line, without a traceback."""


class State(StrEnum):
    """Life cycle of a runtime."""

    CREATED = "created"
    STARTING = "starting"
    RUNNING = "running"
    STOPPING = "stopping"
    STOPPED = "stopped"
    FAILED = "failed"


class ServiceRuntime:
    """Runs one :class:`Service` with its bus. ``start``/``stop`` are called by the app's lifespan."""

    def __init__(
        self,
        service: Service,
        settings: ServiceSettings,
        *,
        clock: Clock = SYSTEM_CLOCK,
        transport: Transport | None = None,
    ) -> None:
        """``transport``: the network the bus joins (default: Zenoh from ``settings.bus``; tests pass a member of
        a :class:`~vlacell.core.memory.MemoryNetwork`)."""
        if not service.name:
            raise ValueError(f"{type(service).__name__} must set a service name")
        self.service = service
        self.settings = settings
        self.clock = clock
        self.bus = Bus(
            settings.bus,
            cell=settings.cell,
            service=service.name,
            instance=settings.instance,
            clock=clock,
            transport=transport,
        )
        self.state = State.CREATED
        self.started_monotonic_ns = clock.monotonic_ns()
        self.http_address: tuple[str, int] | None = None
        self._tasks: set[asyncio.Task[Any]] = set()
        self._failures: list[str] = []
        #: per consume task: messages its handler failed on (each logged and skipped)
        self.handler_errors: dict[str, int] = {}
        self._handler_failures: dict[str, deque[float]] = {}
        self._last_handler_error: dict[str, str] = {}
        self._handler_log = RateLimitedLog(log)

    async def start(self) -> None:
        """Open the bus and start the service. On failure the bus is closed again and the error re-raised.

        With a :class:`~vlacell.core.cellclock.CellClock`, the clock follows ``cell.clock`` from the bus."""
        self.state = State.STARTING
        try:
            await self.bus.open()
            clock = self.clock
            if isinstance(clock, CellClock):
                self.bus.subscribe(CELL_CLOCK, callback=lambda r: _follow(clock, r.message))
            await self.service.start(self)
        except StartupError as exc:
            self.state = State.FAILED
            log.error("service failed to start: %s", exc)
            await self.bus.close()
            raise
        except BaseException:
            self.state = State.FAILED
            log.exception("service failed to start")
            await self.bus.close()
            raise
        self.state = State.RUNNING
        log.info("service started")

    async def stop(self) -> None:
        """Stop the service, cancel its tasks and close the bus, bounded by ``shutdown_timeout_ms``."""
        if self.state in (State.STOPPING, State.STOPPED):
            return
        self.state = State.STOPPING
        budget_s = self.settings.shutdown_timeout_ms / 1000
        try:
            await asyncio.wait_for(self.service.stop(), budget_s * 0.5)
        except TimeoutError:
            log.error("service stop timed out", extra={"budget_s": budget_s * 0.5})
        except Exception:
            log.exception("service stop failed")
        for task in list(self._tasks):
            task.cancel()
        if self._tasks:
            await asyncio.wait(self._tasks, timeout=budget_s * 0.2)
        await self.bus.close(timeout_s=budget_s * 0.3)
        self.state = State.STOPPED
        log.info("service stopped")

    def spawn(self, coro: Coroutine[Any, Any, Any], name: str) -> asyncio.Task[Any]:
        """Run ``coro`` as a background task of this service. If it raises, the error is logged and the
        service reports itself unready with the reason (it is not restarted)."""
        task = asyncio.create_task(coro, name=name)
        self._tasks.add(task)
        task.add_done_callback(self._task_done)
        return task

    def consume[M: Message](
        self, sub: Subscription[M], handler: Callable[[M], Awaitable[None] | None], name: str
    ) -> asyncio.Task[Any]:
        """Spawn a task that hands every message of ``sub`` to ``handler`` (plain or async) until the
        subscription closes.

        Supervised: a handler that raises on one message has that message counted and logged (with the reason,
        rate-limited) and skipped; the task goes on with the next. A handler failing ``HANDLER_FAILURES``
        times within ``HANDLER_WINDOW_S`` makes the service unready with the last reason until it stops
        failing (:meth:`readiness`)."""

        async def run() -> None:
            async for received in sub:
                try:
                    result = handler(received.message)
                    if inspect.isawaitable(result):
                        await result
                except Exception as exc:  # noqa: BLE001 - supervision: counted, logged, skipped
                    self._handler_failed(name, received.key, exc)
                await asyncio.sleep(0)  # a backlog never starves the loop's other work (HTTP, e-stop)

        return self.spawn(run(), name)

    def _handler_failed(self, name: str, key: str, exc: Exception) -> None:
        now = time.monotonic()
        failures = self._handler_failures.setdefault(name, deque(maxlen=HANDLER_FAILURES))
        failures.append(now)
        self.handler_errors[name] = self.handler_errors.get(name, 0) + 1
        reason = f"{type(exc).__name__}: {str(exc)[:300]}"
        self._last_handler_error[name] = reason
        self._handler_log.error(
            f"handler:{name}",
            "message handler failed; the message is skipped",
            task=name,
            key=key,
            reason=reason,
        )
        log.debug("handler failure", exc_info=exc)

    def _task_done(self, task: asyncio.Task[Any]) -> None:
        self._tasks.discard(task)
        if task.cancelled():
            return
        exc = task.exception()
        if exc is not None:
            reason = f"task {task.get_name()} crashed: {type(exc).__name__}: {exc}"
            self._failures.append(reason)
            log.error(reason, exc_info=exc)

    def readiness(self) -> tuple[bool, list[Check]]:
        """Whether the service is ready, and every check with its detail."""
        now = self.clock.monotonic_ns()
        checks = [
            Check("state", self.state is State.RUNNING, self.state.value),
            Check("bus", self.bus.connected, "connected" if self.bus.connected else "not connected"),
        ]
        checks += [Check("tasks", False, failure) for failure in self._failures]
        wall = time.monotonic()
        for name, stamps in self._handler_failures.items():
            recent = [s for s in stamps if wall - s <= HANDLER_WINDOW_S]
            if len(recent) >= HANDLER_FAILURES:
                detail = f"{len(recent)} messages failed within {HANDLER_WINDOW_S:.0f} s; last: "
                checks.append(Check(f"task {name}", False, detail + self._last_handler_error[name]))
        if isinstance(self.clock, CellClock):
            checks.append(cell_clock_check(self.clock))
        if self.state is State.RUNNING:
            try:
                checks += self.service.checks(now)
            except Exception as exc:
                log.exception("readiness checks failed")
                checks.append(Check("checks", False, f"{type(exc).__name__}: {exc}"))
        return all(c.ok for c in checks), checks

    def uptime_s(self) -> float:
        return (self.clock.monotonic_ns() - self.started_monotonic_ns) / 1e9


def _follow(clock: CellClock, tick: ClockTick) -> None:
    """Delivery thread: the cell's time moved on."""
    clock.advance(tick.header.stamp_ns, real_time_factor=tick.real_time_factor, paused=tick.paused)


#: with no tick for this long (host time), the cell's clock counts as stopped (its publisher is gone)
CELL_CLOCK_SILENCE_S = 5.0


def cell_clock_check(clock: CellClock) -> Check:
    """Readiness: the cell's clock ticks (a twin holding time still for the policy still ticks, paused)."""
    silence = clock.wall_ns_since_tick()
    if silence is None and not clock.required:
        return Check("cell clock", True, "the host's (no cell.clock on the bus)")
    if silence is None:
        return Check("cell clock", False, "no tick on cell.clock yet (is the twin's robot service running?)")
    if silence > CELL_CLOCK_SILENCE_S * 1e9:
        return Check("cell clock", False, f"no tick for {silence / 1e9:.1f} s (the twin stopped)")
    state = "paused (lockstep)" if clock.paused else f"{clock.real_time_factor:.2f}x real time"
    return Check("cell clock", True, state)


@contextlib.asynccontextmanager
async def running(runtime: ServiceRuntime) -> AsyncIterator[ServiceRuntime]:
    """Start ``runtime`` for the duration of a ``with`` block (the app lifespan, and embedding in tools); one
    started already (by :func:`vlacell.core.http.serve`) is only stopped at the end."""
    if runtime.state is not State.RUNNING:
        await runtime.start()
    try:
        yield runtime
    finally:
        await runtime.stop()
