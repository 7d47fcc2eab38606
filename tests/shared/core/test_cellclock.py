"""The cell's clock: follows ticks, never goes back, sleeps in cell time, and reaches every service over the bus."""

from __future__ import annotations

import asyncio
import threading

import pytest

from vlacell.contracts.messages import ClockTick
from vlacell.contracts.topics import CELL_CLOCK
from vlacell.core.bus import Bus
from vlacell.core.cellclock import CellClock, stamp_now_ns
from vlacell.core.clock import ManualClock
from vlacell.core.memory import MemoryNetwork
from vlacell.core.runtime import Service, ServiceRuntime, running
from vlacell.core.settings import BusSettings, ClockSource, ServiceSettings

T0 = 1_700_000_000_000_000_000


def test_before_the_first_tick_it_reads_the_fallback_then_the_cell() -> None:
    fallback = ManualClock(start_ns=5, epoch_ns=T0)
    clock = CellClock(fallback)
    assert not clock.started and clock.now_ns() == T0 + 5 and clock.monotonic_ns() == T0 + 5
    clock.advance(T0 + 1_000, real_time_factor=0.3)
    assert clock.started and clock.now_ns() == T0 + 1_000 and clock.real_time_factor == 0.3
    fallback.advance(10**9)  # the host's time no longer matters
    assert clock.now_ns() == T0 + 1_000


def test_it_never_goes_back() -> None:
    clock = CellClock()
    clock.advance(T0 + 10)
    clock.advance(T0 + 5)
    assert clock.now_ns() == T0 + 10 and clock.ticks == 2


async def test_sleep_waits_for_cell_time_not_wall_time() -> None:
    clock = CellClock()
    clock.advance(T0)
    woke: list[int] = []

    async def sleeper() -> None:
        await clock.sleep(0.5)  # half a second of the cell's time
        woke.append(clock.now_ns())

    task = asyncio.create_task(sleeper())
    await asyncio.sleep(0.05)
    clock.advance(T0 + 400_000_000)
    await asyncio.sleep(0.05)
    assert not woke, "0.4 s of cell time is not 0.5 s, however much wall time passed"
    # the twin's thread moves the time on
    threading.Thread(target=clock.advance, args=(T0 + 500_000_000,)).start()
    await asyncio.wait_for(task, 2)
    assert woke == [T0 + 500_000_000]


async def test_sleep_until_a_past_time_returns_at_once_and_cancel_leaves_no_sleeper() -> None:
    clock = CellClock()
    clock.advance(T0 + 100)
    await asyncio.wait_for(clock.sleep_until(T0), 0.1)
    task = asyncio.create_task(clock.sleep_until(T0 + 10**12))
    await asyncio.sleep(0.01)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert clock._sleepers == []


class Idle(Service):
    name = "idle"


async def test_a_service_on_the_cell_clock_follows_the_bus_and_reports_it() -> None:
    network = MemoryNetwork()
    settings = ServiceSettings(cell="c", clock=ClockSource.CELL)
    clock = CellClock()
    runtime = ServiceRuntime(Idle(), settings, clock=clock, transport=network.transport())
    twin = Bus(BusSettings(), cell="c", service="robot", transport=network.transport())
    async with running(runtime):
        await twin.open()
        ready, checks = runtime.readiness()
        assert not ready and "no tick on cell.clock yet" in {c.name: c.detail for c in checks}["cell clock"]
        pub = twin.publisher(CELL_CLOCK)
        pub.put(ClockTick(header=pub.header(stamp_ns=T0 + 42), real_time_factor=2.5))
        assert clock.now_ns() == T0 + 42, "the tick is in effect once put returns (in-memory delivery)"
        assert runtime.bus.clock is clock
        ready, checks = runtime.readiness()
        assert ready and {c.name: c.detail for c in checks}["cell clock"] == "2.50x real time"
        pub.put(ClockTick(header=pub.header(stamp_ns=T0 + 42), real_time_factor=0.0, paused=True))
        assert {c.name: c.detail for c in runtime.readiness()[1]}["cell clock"] == "paused (lockstep)"
        await twin.close()


async def test_a_service_on_the_host_clock_ignores_the_cell_clock() -> None:
    network = MemoryNetwork()
    runtime = ServiceRuntime(Idle(), ServiceSettings(cell="c"), transport=network.transport())
    async with running(runtime):
        names = [c.name for c in runtime.readiness()[1]]
        assert "cell clock" not in names and runtime.readiness()[0]


async def test_before_any_tick_sleeps_follow_the_fallback_clock() -> None:
    """A cell without a twin (``clock=auto`` on a real cell): time and sleeps are the host's."""
    clock = CellClock(required=False)
    start = clock.now_ns()
    await asyncio.wait_for(clock.sleep(0.05), 1.0)
    assert clock.now_ns() - start >= 50_000_000 and not clock.started
    due = clock.now_ns() + 10**9
    waiter = asyncio.create_task(clock.sleep_until(due))
    await asyncio.sleep(0.05)
    clock.advance(due)  # the twin appears: its time takes over at once
    await asyncio.wait_for(waiter, 1.0)


class FakeHost:
    """The host's monotonic clock, moved by hand."""

    def __init__(self) -> None:
        self.ns = 10**12

    def __call__(self) -> int:
        return self.ns


TICK = 8_000_000


@pytest.mark.parametrize(
    ("since_tick_ns", "rtf", "paused", "stamp_offset_ns"),
    [
        (0, 1.0, False, 0),  # right on the tick
        (3_000_000, 1.0, False, 3_000_000),  # between ticks: the host time since the tick
        (3_000_000, 0.5, False, 1_500_000),  # a twin at half real time: half of it
        (3_000_000, 0.0, False, 3_000_000),  # no factor reported yet: real time
        (20_000_000, 1.0, False, TICK),  # never past the next tick's time (it is late, or the twin slowed)
        (3_000_000, 1.0, True, 0),  # the twin holds the time: it does not pass
    ],
)
def test_stamps_read_between_ticks(
    since_tick_ns: int, rtf: float, paused: bool, stamp_offset_ns: int
) -> None:
    host = FakeHost()
    clock = CellClock(host_monotonic_ns=host)
    clock.advance(T0, real_time_factor=rtf)
    assert clock.stamp_ns() == T0, "one tick: no interval known yet, the tick's time"
    clock.advance(T0 + TICK, real_time_factor=rtf, paused=paused)
    host.ns += since_tick_ns
    assert clock.stamp_ns() == T0 + TICK + stamp_offset_ns
    assert clock.now_ns() == T0 + TICK, "scheduling keeps to the ticks"
    assert stamp_now_ns(clock) == clock.stamp_ns() and stamp_now_ns(ManualClock(epoch_ns=T0)) == T0


def test_stamps_before_the_first_tick_read_the_fallback() -> None:
    clock = CellClock(ManualClock(start_ns=7, epoch_ns=T0), host_monotonic_ns=FakeHost())
    assert clock.stamp_ns() == T0 + 7
