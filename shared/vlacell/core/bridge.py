"""The one bridge from Zenoh's threads into asyncio.

Zenoh calls subscriber callbacks on its own threads; asyncio code must only be touched from the loop's
thread. :class:`BridgeQueue` is the single crossing point: any thread calls :meth:`BridgeQueue.put`, one
asyncio task awaits :meth:`BridgeQueue.get`. The queue is bounded either way:

- ``LATEST`` (streams): a full queue drops its *oldest* item; ``put`` never blocks the calling thread.
- ``LOSSLESS`` (commands, recording): a full queue makes ``put`` wait (backpressure into Zenoh, which with
  congestion control BLOCK reaches the publisher) up to ``block_timeout_s``; only then is the item dropped,
  and the caller learns it from the return value. A producer on the loop's own thread (Zenoh delivers a
  session's local publications synchronously in ``put``) cannot wait for the consumer it would block, so its
  items are queued past the depth instead of deadlocking.

The loop is woken with at most one pending ``call_soon_threadsafe`` at a time, so a stalled loop never
accumulates callbacks (or payloads) beyond the queue's depth.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections import deque
from enum import Enum

from vlacell.contracts.topics import Delivery


class PutResult(Enum):
    """What :meth:`BridgeQueue.put` did with an item."""

    QUEUED = "queued"
    #: queued, and the oldest item was dropped to make room (``LATEST`` only)
    REPLACED_OLDEST = "replaced_oldest"
    #: not queued: the queue is closed, or a ``LOSSLESS`` queue stayed full for the whole timeout
    DROPPED = "dropped"


class QueueClosed(Exception):
    """Raised by :meth:`BridgeQueue.get` once the queue is closed and drained."""


class BridgeQueue[T]:
    """Bounded queue from any thread to a single asyncio consumer on ``loop``."""

    def __init__(
        self,
        loop: asyncio.AbstractEventLoop,
        delivery: Delivery,
        depth: int,
        block_timeout_s: float = 1.0,
    ) -> None:
        if depth < 1:
            raise ValueError("queue depth must be >= 1")
        self._loop = loop
        self._delivery = delivery
        self._depth = depth
        self._block_timeout_s = block_timeout_s
        self._items: deque[T] = deque()
        self._lock = threading.Lock()
        self._not_full = threading.Condition(self._lock)
        self._wake_pending = False
        self._closed = False
        self._waiter: asyncio.Future[None] | None = None  # loop thread only
        self._loop_thread = threading.get_ident()  # constructed on the loop's thread

    @property
    def delivery(self) -> Delivery:
        return self._delivery

    @property
    def depth(self) -> int:
        return self._depth

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        with self._lock:
            return self._closed

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)

    def put(self, item: T) -> PutResult:
        """Offer ``item`` from any thread (see the module docstring for the policy). Never raises."""
        result = PutResult.QUEUED
        with self._lock:
            if self._closed:
                return PutResult.DROPPED
            if self._delivery is Delivery.LATEST:
                if len(self._items) >= self._depth:
                    self._items.popleft()
                    result = PutResult.REPLACED_OLDEST
            elif threading.get_ident() != self._loop_thread:
                deadline = time.monotonic() + self._block_timeout_s
                while len(self._items) >= self._depth and not self._closed:
                    remaining = deadline - time.monotonic()
                    if remaining <= 0:
                        return PutResult.DROPPED
                    self._not_full.wait(remaining)
                if self._closed:
                    return PutResult.DROPPED
            self._items.append(item)
            wake = not self._wake_pending
            self._wake_pending = True
        if wake:
            try:
                self._loop.call_soon_threadsafe(self._wake)
            except RuntimeError:  # the loop is closed: nobody will ever consume this
                with self._lock:
                    self._closed = True
                    self._items.clear()
                return PutResult.DROPPED
        return result

    def _wake(self) -> None:
        with self._lock:
            self._wake_pending = False
        waiter = self._waiter
        if waiter is not None and not waiter.done():
            waiter.set_result(None)

    def get_nowait(self) -> T | None:
        """The oldest queued item, or ``None`` if empty. Loop thread only."""
        with self._lock:
            if not self._items:
                return None
            item = self._items.popleft()
            self._not_full.notify()
            return item

    async def get(self) -> T:
        """Wait for the oldest item. Raises :class:`QueueClosed` once closed and empty. One consumer only."""
        while True:
            with self._lock:
                if self._items:
                    item = self._items.popleft()
                    self._not_full.notify()
                    return item
                if self._closed:
                    raise QueueClosed
            waiter = self._loop.create_future()
            self._waiter = waiter
            try:
                await waiter
            finally:
                self._waiter = None

    def close(self) -> None:
        """Stop accepting items, release blocked producers and wake the consumer. Thread-safe, idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._not_full.notify_all()
            wake = not self._wake_pending
            self._wake_pending = True
        if wake:
            try:
                self._loop.call_soon_threadsafe(self._wake)
            except RuntimeError:  # loop already closed: there is no consumer left to wake
                return
