"""The thread-to-asyncio bridge: drop-oldest for streams, backpressure for lossless, never a deadlock."""

from __future__ import annotations

import asyncio
import threading
import time

import pytest

from vlacell.contracts.topics import Delivery
from vlacell.core.bridge import BridgeQueue, PutResult, QueueClosed


async def test_latest_keeps_the_newest_and_never_blocks_the_producer() -> None:
    queue: BridgeQueue[int] = BridgeQueue(asyncio.get_running_loop(), Delivery.LATEST, depth=2)
    results: list[PutResult] = []
    thread = threading.Thread(target=lambda: results.extend(queue.put(i) for i in range(100)))
    thread.start()
    thread.join(5)
    assert not thread.is_alive()
    assert results[:2] == [PutResult.QUEUED, PutResult.QUEUED]
    assert results[2:] == [PutResult.REPLACED_OLDEST] * 98
    assert [await queue.get(), await queue.get()] == [98, 99]
    assert queue.get_nowait() is None


async def test_lossless_applies_backpressure_then_delivers_everything_in_order() -> None:
    queue: BridgeQueue[int] = BridgeQueue(
        asyncio.get_running_loop(), Delivery.LOSSLESS, depth=4, block_timeout_s=5
    )
    results: list[PutResult] = []
    thread = threading.Thread(target=lambda: results.extend(queue.put(i) for i in range(50)))
    thread.start()
    await asyncio.sleep(0.1)
    assert len(queue) == 4 and thread.is_alive(), "the producer waits while the queue is full"
    got = [await queue.get() for _ in range(50)]
    thread.join(5)
    assert got == list(range(50))
    assert results == [PutResult.QUEUED] * 50


async def test_lossless_drops_only_after_the_timeout() -> None:
    queue: BridgeQueue[int] = BridgeQueue(
        asyncio.get_running_loop(), Delivery.LOSSLESS, depth=1, block_timeout_s=0.05
    )
    out: list[PutResult] = []
    thread = threading.Thread(target=lambda: out.extend([queue.put(1), queue.put(2)]))
    start = time.monotonic()
    thread.start()
    await asyncio.to_thread(thread.join, 5)
    assert out == [PutResult.QUEUED, PutResult.DROPPED]
    assert time.monotonic() - start >= 0.05
    assert await queue.get() == 1


async def test_a_producer_on_the_loop_thread_never_deadlocks() -> None:
    queue: BridgeQueue[int] = BridgeQueue(
        asyncio.get_running_loop(), Delivery.LOSSLESS, depth=1, block_timeout_s=5
    )
    start = time.monotonic()
    assert [queue.put(i) for i in range(3)] == [PutResult.QUEUED] * 3
    assert time.monotonic() - start < 1
    assert [await queue.get() for _ in range(3)] == [0, 1, 2]


async def test_close_wakes_the_consumer_after_draining() -> None:
    queue: BridgeQueue[int] = BridgeQueue(asyncio.get_running_loop(), Delivery.LATEST, depth=4)
    queue.put(1)
    consumer = asyncio.create_task(queue.get())
    assert await consumer == 1
    waiting = asyncio.create_task(queue.get())
    await asyncio.sleep(0.01)
    threading.Thread(target=queue.close).start()
    with pytest.raises(QueueClosed):
        await asyncio.wait_for(waiting, 2)
    assert queue.put(2) is PutResult.DROPPED


async def test_close_releases_a_blocked_producer() -> None:
    queue: BridgeQueue[int] = BridgeQueue(
        asyncio.get_running_loop(), Delivery.LOSSLESS, depth=1, block_timeout_s=30
    )
    queue.put(0)
    out: list[PutResult] = []
    thread = threading.Thread(target=lambda: out.append(queue.put(1)))
    thread.start()
    await asyncio.sleep(0.05)
    queue.close()
    await asyncio.to_thread(thread.join, 5)
    assert out == [PutResult.DROPPED]


async def test_a_stalled_loop_gets_at_most_one_pending_wakeup() -> None:
    loop = asyncio.get_running_loop()
    calls = 0
    original = loop.call_soon_threadsafe

    def counting(*args: object, **kwargs: object) -> asyncio.Handle:
        nonlocal calls
        calls += 1
        return original(*args, **kwargs)  # type: ignore[arg-type]

    loop.call_soon_threadsafe = counting  # type: ignore[method-assign]
    try:
        queue: BridgeQueue[int] = BridgeQueue(loop, Delivery.LATEST, depth=1)
        thread = threading.Thread(target=lambda: [queue.put(i) for i in range(1000)])
        thread.start()
        thread.join(5)  # the loop is blocked in join: no wake-up can run meanwhile
        assert calls == 1
    finally:
        loop.call_soon_threadsafe = original  # type: ignore[method-assign]
    assert await queue.get() == 999


def test_depth_must_be_positive() -> None:
    loop = asyncio.new_event_loop()
    try:
        with pytest.raises(ValueError, match="depth"):
            BridgeQueue(loop, Delivery.LATEST, depth=0)
    finally:
        loop.close()
