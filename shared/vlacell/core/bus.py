"""The typed bus: one network membership per process, typed publishers and subscriptions, presence, counters.

The network is a :class:`~vlacell.core.transport.Transport`: Zenoh by default
(:class:`~vlacell.core.zenoh_transport.ZenohTransport`, built from the bus settings), or an in-memory network
for tests (:mod:`vlacell.core.memory`); everything here behaves the same on both.

Typing: a :class:`~vlacell.contracts.topics.Topic` carries its message type, so ``bus.publisher(ROBOT_STATE)`` is
a ``Publisher[RobotState]`` and ``bus.subscribe(ROBOT_STATE)`` a ``Subscription[RobotState]``.

Threading: the bus is opened, used and closed from one asyncio event loop. The transport delivers samples on
its own threads; the subscription callbacks there only decode and validate the payload, count it and hand it
to a :class:`~vlacell.core.bridge.BridgeQueue` (the one bridge into asyncio). A malformed payload or one of a
foreign schema is counted as *rejected*, logged (rate-limited) and dropped; the subscription keeps going. On a
latest-wins subscription a newer message replacing an unconsumed one is counted as *superseded*, not dropped:
``dropped`` counts only messages lost against a topic's contract.

Publishing (:meth:`Publisher.put`) is synchronous and cheap; on a topic whose QoS is congestion BLOCK it can
wait while the transmission queue is full. :meth:`Publisher.wait_matched` waits until a subscriber is there
(instead of sleeping for declarations to propagate).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from typing import Any

from vlacell.contracts.limits import MAX_ENCODING_CHARS
from vlacell.contracts.messages import (
    DecodeError,
    Header,
    Message,
    SchemaError,
    check_version,
    decode_as,
    encode,
    encoding_of,
)
from vlacell.contracts.messages.codec import parse_encoding
from vlacell.contracts.topics import (
    REPLAY,
    Delivery,
    Topic,
    cell_pattern,
    liveliness_key,
    liveliness_pattern,
)
from vlacell.core.bridge import BridgeQueue, PutResult, QueueClosed
from vlacell.core.clock import SYSTEM_CLOCK, Clock
from vlacell.core.logs import RateLimitedLog
from vlacell.core.settings import BusSettings
from vlacell.core.transport import Declared, Transport, TransportError, TransportPublisher

log = logging.getLogger(__name__)


class BusError(RuntimeError):
    """The bus is not open, or the network refused an operation."""


@dataclass
class TopicCounters:
    """Traffic counters of one key expression in one direction set. Thread-safe increments."""

    key: str
    topic: str
    sent: int = 0
    received: int = 0
    dropped: int = 0
    superseded: int = 0
    rejected: int = 0
    bytes_sent: int = 0
    bytes_received: int = 0
    last_received_monotonic_ns: int | None = None
    last_rejection: str = ""
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False, compare=False)

    def add(self, **deltas: int) -> None:
        """Add to the named counters atomically."""
        with self._lock:
            for name, delta in deltas.items():
                setattr(self, name, getattr(self, name) + delta)

    def accept(self, now_monotonic_ns: int) -> None:
        """Record that a valid message was accepted at ``now_monotonic_ns``."""
        with self._lock:
            self.last_received_monotonic_ns = now_monotonic_ns

    def reject(self, reason: str) -> None:
        """Count a rejected message and keep its reason (truncated) for /readyz and /metrics."""
        with self._lock:
            self.rejected += 1
            self.last_rejection = reason[:500]

    def snapshot(self) -> dict[str, Any]:
        """A consistent copy of every counter."""
        with self._lock:
            return {
                "key": self.key,
                "topic": self.topic,
                "sent": self.sent,
                "received": self.received,
                "dropped": self.dropped,
                "superseded": self.superseded,
                "rejected": self.rejected,
                "bytes_sent": self.bytes_sent,
                "bytes_received": self.bytes_received,
                "last_received_monotonic_ns": self.last_received_monotonic_ns,
                "last_rejection": self.last_rejection,
            }


@dataclass(frozen=True)
class Received[M: Message]:
    """A decoded message with where and when it arrived (monotonic ns of this host)."""

    message: M
    key: str
    received_monotonic_ns: int


@dataclass(frozen=True)
class RawSample:
    """A sample exactly as it crossed the bus (for recording): key, payload bytes, encoding string."""

    key: str
    payload: bytes
    encoding: str
    received_monotonic_ns: int
    received_wall_ns: int


class Publisher[M: Message]:
    """Typed publisher of one key expression. Create with :meth:`Bus.publisher`. Loop thread only."""

    def __init__(
        self,
        bus: Bus,
        topic: Topic[M],
        key: str,
        tpub: TransportPublisher,
        counters: TopicCounters,
        clock: Clock,
    ) -> None:
        self._bus = bus
        self.topic = topic
        self.key = key
        self._tpub: TransportPublisher | None = tpub
        self._counters = counters
        self._clock = clock
        self._encoding = encoding_of(topic.message)
        self._seq = 0

    def header(self, *, stamp_ns: int | None = None, frame_id: str = "") -> Header:
        """The next header of this publisher: stamp now (or ``stamp_ns``), sequence +1, this service as source."""
        header = Header(
            stamp_ns=self._clock.now_ns() if stamp_ns is None else stamp_ns,
            seq=self._seq,
            source=self._bus.service,
            frame_id=frame_id,
        )
        self._seq += 1
        return header

    def put(self, message: M) -> None:
        """Publish ``message``. Raises ``TypeError`` for a message of another type, :class:`BusError` if closed."""
        if type(message) is not self.topic.message:
            raise TypeError(
                f"topic {self.topic.name} carries {self.topic.message.__name__}, not {type(message).__name__}"
            )
        if self._tpub is None:
            raise BusError(f"publisher on {self.key} is closed")
        payload = encode(message)
        try:
            self._tpub.put(payload, self._encoding)
        except TransportError as exc:
            raise BusError(str(exc)) from exc
        self._counters.add(sent=1, bytes_sent=len(payload))

    @property
    def matching(self) -> bool:
        """Whether a subscriber of this key exists anywhere on the network right now."""
        return self._tpub is not None and self._tpub.matching()

    async def wait_matched(self, timeout_s: float = 5.0) -> None:
        """Wait until :attr:`matching` (a subscriber's declaration reached this process).

        Raises ``TimeoutError`` after ``timeout_s``."""
        await _wait_until(lambda: self.matching, timeout_s, f"no subscriber of {self.key}")

    def close(self) -> None:
        """Undeclare the publisher (idempotent)."""
        if self._tpub is not None:
            self._tpub.undeclare()
            self._tpub = None


class RawPublisher:
    """Publisher of encoded payloads on one key (see :meth:`Bus.raw_publisher`). Thread-safe (the transport's
    put)."""

    def __init__(self, key: str, tpub: TransportPublisher, counters: TopicCounters) -> None:
        self.key = key
        self._tpub: TransportPublisher | None = tpub
        self._counters = counters

    def put(self, payload: bytes, encoding: str) -> None:
        """Publish ``payload`` as is with ``encoding``. Raises :class:`BusError` if closed, for an encoding longer
        than ``MAX_ENCODING_CHARS`` (a foreign recording's; Zenoh cannot carry it), or if the network fails."""
        if self._tpub is None:
            raise BusError(f"publisher on {self.key} is closed")
        if len(encoding) > MAX_ENCODING_CHARS:
            raise BusError(
                f"an encoding of {len(encoding)} characters cannot be published (at most {MAX_ENCODING_CHARS})"
            )
        try:
            self._tpub.put(payload, encoding)
        except TransportError as exc:
            raise BusError(str(exc)) from exc
        self._counters.add(sent=1, bytes_sent=len(payload))

    @property
    def matching(self) -> bool:
        """Whether a subscriber of this key exists anywhere on the network right now."""
        return self._tpub is not None and self._tpub.matching()

    def close(self) -> None:
        """Undeclare the publisher (idempotent)."""
        if self._tpub is not None:
            self._tpub.undeclare()
            self._tpub = None


class _SubscriptionBase[T]:
    """Common part of typed and raw subscriptions: the Zenoh subscriber and the bridge queue."""

    def __init__(self, key: str, queue: BridgeQueue[T], counters: TopicCounters) -> None:
        self.key = key
        self.counters = counters
        self._queue = queue
        self._declared: Declared | None = None

    def _attach(self, declared: Declared) -> None:
        self._declared = declared

    async def get(self) -> T:
        """Wait for the next item. Raises :class:`~vlacell.core.bridge.QueueClosed` after :meth:`close`."""
        return await self._queue.get()

    def get_nowait(self) -> T | None:
        """The next queued item, or ``None``."""
        return self._queue.get_nowait()

    async def __aiter__(self) -> AsyncIterator[T]:
        while True:
            try:
                yield await self._queue.get()
            except QueueClosed:
                return

    def age_ns(self, now_monotonic_ns: int) -> int | None:
        """Nanoseconds since the last accepted sample, or ``None`` if none arrived yet."""
        last = self.counters.last_received_monotonic_ns
        return None if last is None else now_monotonic_ns - last

    def close(self) -> None:
        """Undeclare the subscriber and close the queue (idempotent)."""
        if self._declared is not None:
            self._declared.undeclare()
            self._declared = None
        self._queue.close()


class Subscription[M: Message](_SubscriptionBase[Received[M]]):
    """Typed subscription of one topic (one key or all instances of a templated one)."""

    def __init__(
        self,
        topic: Topic[M],
        key: str,
        queue: BridgeQueue[Received[M]],
        counters: TopicCounters,
        clock: Clock,
        warn: RateLimitedLog,
        callback: Callable[[Received[M]], None] | None = None,
    ) -> None:
        super().__init__(key, queue, counters)
        self.topic = topic
        self._clock = clock
        self._warn = warn
        self._callback = callback
        self.latest: M | None = None

    def _on_sample(self, key: str, payload: bytes, encoding: str) -> None:
        """Delivery thread: decode, validate, count, bridge. Never raises into the transport."""
        try:
            now = self._clock.monotonic_ns()
            self.counters.add(received=1, bytes_received=len(payload))
            try:
                message = self._decode(payload, encoding)
            except (SchemaError, DecodeError) as exc:
                self.counters.reject(str(exc))
                self._warn.warning(f"reject:{self.key}", "rejected message", key=key, reason=str(exc)[:500])
                return
            self.counters.accept(now)
            self.latest = message
            if self._callback is not None:
                self._callback(Received(message, key, now))
            else:
                _count(self.counters, self._queue.put(Received(message, key, now)))
        except Exception:
            log.exception("subscription callback failed", extra={"key": self.key})
            self.counters.add(dropped=1)

    def _on_oversize(self, key: str, size: int, encoding: str) -> None:
        """Delivery thread: a payload over the topic's bound, refused before it was copied or decoded."""
        self.counters.add(received=1, bytes_received=size)
        reason = (
            f"a payload of {size} bytes is over {self.topic.name}'s bound of {self.topic.max_bytes} bytes"
        )
        self.counters.reject(reason)
        self._warn.warning(f"reject:{self.key}", "rejected message", key=key, reason=reason)

    def _decode(self, payload: bytes, encoding: str) -> M:
        schema, version = parse_encoding(encoding)
        want = self.topic.message
        if schema != want.SCHEMA:
            raise SchemaError(f"topic {self.topic.name} carries {want.SCHEMA}, payload is {schema}")
        check_version(want, version)
        return decode_as(want, payload)

    async def get(self) -> Received[M]:
        """Wait for the next message. Raises :class:`BusError` on a callback subscription, and
        :class:`~vlacell.core.bridge.QueueClosed` after :meth:`close`."""
        if self._callback is not None:
            raise BusError(f"subscription to {self.key} delivers to a callback, not a queue")
        return await super().get()

    async def next_message(self) -> M:
        """Wait for the next message itself (without the envelope)."""
        return (await self.get()).message


class RawSubscription(_SubscriptionBase[RawSample]):
    """Undecoded subscription of any key expression (the recorder's view of the bus)."""

    def __init__(
        self,
        key: str,
        queue: BridgeQueue[RawSample],
        counters: TopicCounters,
        clock: Clock,
        callback: Callable[[RawSample], None] | None = None,
    ) -> None:
        super().__init__(key, queue, counters)
        self._clock = clock
        self._callback = callback

    def _on_sample(self, key: str, payload: bytes, encoding: str) -> None:
        """Delivery thread: wrap and bridge. Never raises into the transport."""
        try:
            raw = RawSample(key, payload, encoding, self._clock.monotonic_ns(), self._clock.now_ns())
            self.counters.add(received=1, bytes_received=len(payload))
            self.counters.accept(raw.received_monotonic_ns)
            if self._callback is not None:
                self._callback(raw)
            else:
                _count(self.counters, self._queue.put(raw))
        except Exception:
            log.exception("raw subscription callback failed", extra={"key": self.key})
            self.counters.add(dropped=1)


def _count(counters: TopicCounters, result: PutResult) -> None:
    """Count what the bridge did with a delivered item: superseded (latest-wins) or dropped."""
    if result is PutResult.REPLACED_OLDEST:
        counters.add(superseded=1)
    elif result is PutResult.DROPPED:
        counters.add(dropped=1)


async def _wait_until(condition: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Poll ``condition`` every 2 ms until it holds. Raises ``TimeoutError`` (with ``what``) after ``timeout_s``."""
    deadline = asyncio.get_running_loop().time() + timeout_s
    while not condition():
        if asyncio.get_running_loop().time() >= deadline:
            raise TimeoutError(f"{what} within {timeout_s} s")
        await asyncio.sleep(0.002)


class Bus:
    """One network membership of one service in one cell. See the module docstring for threading.

    ``transport``: the network to join; by default a Zenoh session built from ``settings``. The in-memory
    network of :mod:`vlacell.core.memory` makes the same bus testable without Zenoh.
    """

    def __init__(
        self,
        settings: BusSettings,
        *,
        cell: str,
        service: str,
        instance: str = "",
        clock: Clock = SYSTEM_CLOCK,
        transport: Transport | None = None,
    ) -> None:
        self.settings = settings
        self.cell = cell
        self.service = service
        self._instance = instance
        self.clock = clock
        if transport is None:
            from vlacell.core.zenoh_transport import ZenohTransport

            transport = ZenohTransport(settings, identity=service, cell=cell)
        self._transport: Transport = transport
        self._opened = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self._token: Declared | None = None
        self._publishers: list[Publisher[Any]] = []
        self._raw_publishers: list[RawPublisher] = []
        self._subscriptions: list[_SubscriptionBase[Any]] = []
        self._counters: dict[tuple[str, str], TopicCounters] = {}
        self._warn = RateLimitedLog(log)
        self._alive: dict[str, set[str]] = {}
        self._presence_changed: asyncio.Condition | None = None
        self._presence_task: asyncio.Task[None] | None = None
        self._presence_sub: Declared | None = None
        self._presence_queue: BridgeQueue[tuple[str, bool]] | None = None

    # -- lifecycle ------------------------------------------------------------------------------------

    @property
    def instance(self) -> str:
        """This process's instance name (the network id unless set)."""
        return self._instance

    @property
    def is_open(self) -> bool:
        return self._opened and self._transport.is_open

    @property
    def connected(self) -> bool:
        """Open, and linked to at least one peer or router whenever ``connect`` endpoints are configured."""
        return self.is_open and self._transport.linked()

    async def open(self) -> None:
        """Join the network, declare this instance's liveliness token, start tracking presence.

        Raises :class:`BusError` if the network cannot be joined (bad endpoint, port in use, client without
        router).
        """
        if self._opened:
            raise BusError("bus already open")
        self._loop = asyncio.get_running_loop()
        try:
            await asyncio.to_thread(self._transport.open)
        except TransportError as exc:
            raise BusError(str(exc)) from exc
        self._opened = True
        if not self._instance:
            self._instance = self._transport.zid
        self._presence_changed = asyncio.Condition()
        queue: BridgeQueue[tuple[str, bool]] = BridgeQueue(self._loop, Delivery.LOSSLESS, depth=1024)
        self._presence_queue = queue
        self._presence_sub = self._transport.declare_presence_subscriber(
            liveliness_pattern(self.cell), lambda key, alive: _offer(queue, (key, alive))
        )
        self._presence_task = asyncio.create_task(self._track_presence(), name="bus-presence")
        self._token = self._transport.declare_token(liveliness_key(self.cell, self.service, self._instance))
        log.info(
            "bus open",
            extra={"mode": self.settings.mode.value, "zid": self._transport.zid, "cell": self.cell},
        )

    async def close(self, timeout_s: float = 1.0) -> None:
        """Undeclare everything and leave the network within ``timeout_s`` (idempotent)."""
        if not self._opened:
            return
        for sub in self._subscriptions:
            sub.close()
        for pub in self._publishers:
            pub.close()
        for raw in self._raw_publishers:
            raw.close()
        self._subscriptions.clear()
        self._publishers.clear()
        self._raw_publishers.clear()
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        if self._presence_sub is not None:
            self._presence_sub.undeclare()
        if self._presence_queue is not None:
            self._presence_queue.close()
        if self._presence_task is not None:
            with contextlib.suppress(asyncio.CancelledError):
                await self._presence_task
        self._opened = False
        try:
            await asyncio.wait_for(asyncio.to_thread(self._transport.close), timeout_s)
        except TimeoutError:
            log.error("the network session did not close in time", extra={"timeout_s": timeout_s})
            return
        log.info("bus closed", extra={"zid": self._instance})

    def _require_open(self) -> Transport:
        if not self._opened or self._loop is None:
            raise BusError("bus is not open")
        return self._transport

    def _counter(self, key: str, topic: str) -> TopicCounters:
        counters = self._counters.get((key, topic))
        if counters is None:
            counters = self._counters[(key, topic)] = TopicCounters(key, topic)
        return counters

    # -- publish / subscribe --------------------------------------------------------------------------

    def publisher[M: Message](self, topic: Topic[M], **params: str) -> Publisher[M]:
        """Declare a typed publisher on ``topic`` (placeholders filled from ``params``) with its QoS."""
        transport = self._require_open()
        key = topic.key(self.cell, **params)
        try:
            tpub = transport.declare_publisher(key, encoding_of(topic.message), topic.qos)
        except TransportError as exc:
            raise BusError(str(exc)) from exc
        pub = Publisher(self, topic, key, tpub, self._counter(key, topic.name), self.clock)
        self._publishers.append(pub)
        return pub

    def subscribe[M: Message](
        self,
        topic: Topic[M],
        *,
        depth: int | None = None,
        delivery: Delivery | None = None,
        callback: Callable[[Received[M]], None] | None = None,
        **params: str,
    ) -> Subscription[M]:
        """Subscribe to ``topic``: one instance (placeholders in ``params``) or, with none given, all of them.

        ``depth`` and ``delivery`` override the topic's QoS for this subscriber (e.g. a recorder that must not
        lose stream messages subscribes with ``delivery=LOSSLESS``).

        ``callback``: instead of queueing for an asyncio consumer, call ``callback(received)`` on Zenoh's
        delivery thread right after validation: the lowest-latency path, for consumers that live on their own
        thread (the robot's control loop). It must be quick and must not block or call Zenoh; an exception is
        logged and counted as dropped. Such a subscription has no queue (``get`` raises).
        """
        transport = self._require_open()
        assert self._loop is not None
        key = topic.key(self.cell, **params) if params or not topic.placeholders else topic.pattern(self.cell)
        queue: BridgeQueue[Received[M]] = BridgeQueue(
            self._loop,
            delivery or topic.qos.delivery,
            depth or topic.qos.depth,
            self.settings.lossless_block_timeout_ms / 1000,
        )
        sub = Subscription(
            topic, key, queue, self._counter(key, topic.name), self.clock, self._warn, callback
        )
        try:
            sub._attach(transport.declare_subscriber(key, sub._on_sample, topic.max_bytes, sub._on_oversize))
        except TransportError as exc:
            raise BusError(str(exc)) from exc
        self._subscriptions.append(sub)
        return sub

    def subscribe_raw(
        self,
        key_expr: str,
        *,
        depth: int = 4096,
        delivery: Delivery = Delivery.LOSSLESS,
        callback: Callable[[RawSample], None] | None = None,
    ) -> RawSubscription:
        """Subscribe to any key expression of this cell without decoding (recording, bridging).

        ``callback``: call ``callback(sample)`` on Zenoh's delivery thread instead of queueing for asyncio (the
        recorder hands samples straight to its writer thread); the same rules as :meth:`subscribe`'s.
        """
        transport = self._require_open()
        assert self._loop is not None
        if not _inside_cell(key_expr, self.cell):
            raise ValueError(f"{key_expr!r} is outside cell {self.cell!r}")
        queue: BridgeQueue[RawSample] = BridgeQueue(
            self._loop, delivery, depth, self.settings.lossless_block_timeout_ms / 1000
        )
        sub = RawSubscription(key_expr, queue, self._counter(key_expr, "*raw*"), self.clock, callback)
        try:
            sub._attach(transport.declare_subscriber(key_expr, sub._on_sample))
        except TransportError as exc:
            raise BusError(str(exc)) from exc
        self._subscriptions.append(sub)
        return sub

    def raw_publisher(self, key: str) -> RawPublisher:
        """Publish already-encoded payloads on ``key`` of this cell (replay of recordings).

        Lossless: congestion control blocks rather than drops. Raises ``ValueError`` for a key outside the cell.
        """
        transport = self._require_open()
        if not _inside_cell(key, self.cell) or any(c in key for c in "*$?#"):
            raise ValueError(f"{key!r} is not a concrete key of cell {self.cell!r}")
        try:
            tpub = transport.declare_publisher(key, "", REPLAY)
        except TransportError as exc:
            raise BusError(str(exc)) from exc
        pub = RawPublisher(key, tpub, self._counter(key, "*raw*"))
        self._raw_publishers.append(pub)
        return pub

    def declared(self) -> tuple[frozenset[str], frozenset[str]]:
        """The topics (by name) this session declared so far: (published, subscribed). What the topic table's
        ``publishers`` / ``subscribers`` say of this identity is checked against it."""
        return (
            frozenset(p.topic.name for p in self._publishers),
            frozenset(s.topic.name for s in self._subscriptions if isinstance(s, Subscription)),
        )

    def counters(self) -> list[dict[str, Any]]:
        """Snapshots of every topic's counters (for /metrics)."""
        return [c.snapshot() for c in self._counters.values()]

    # -- presence -------------------------------------------------------------------------------------

    def alive(self) -> dict[str, set[str]]:
        """Service name -> instances currently holding a liveliness token in this cell (self included)."""
        return {service: set(instances) for service, instances in self._alive.items() if instances}

    async def wait_for_service(self, service: str, *, present: bool = True, timeout_s: float = 5.0) -> None:
        """Wait until ``service`` has (or, with ``present=False``, no longer has) an instance alive.

        Raises ``TimeoutError`` after ``timeout_s``.
        """
        if self._presence_changed is None:
            raise BusError("bus is not open")
        condition = self._presence_changed
        async with condition:
            await asyncio.wait_for(
                condition.wait_for(lambda: bool(self._alive.get(service)) == present), timeout_s
            )

    async def _track_presence(self) -> None:
        assert self._presence_queue is not None and self._presence_changed is not None
        prefix = liveliness_pattern(self.cell).removesuffix("**")
        while True:
            try:
                key, alive = await self._presence_queue.get()
            except QueueClosed:
                return
            parts = key.removeprefix(prefix).split("/")
            if len(parts) != 2:
                log.warning("ignoring malformed liveliness key", extra={"key": key})
                continue
            service, instance = parts
            instances = self._alive.setdefault(service, set())
            if alive:
                instances.add(instance)
            else:
                instances.discard(instance)
            log.info(
                "service %s", "appeared" if alive else "vanished", extra={"peer": service, "id": instance}
            )
            async with self._presence_changed:
                self._presence_changed.notify_all()


def _offer[T](queue: BridgeQueue[T], item: T) -> None:
    """Hand ``item`` to ``queue`` from a delivery thread (a full presence queue is logged, never raised)."""
    if queue.put(item) is PutResult.DROPPED and not queue.closed:
        log.error("presence change lost: queue full or closed", extra={"item": str(item)[:200]})


def _inside_cell(key_expr: str, cell: str) -> bool:
    """Whether every key ``key_expr`` names lies below ``vlacell/<cell>/`` (wildcards allowed after it)."""
    prefix = cell_pattern(cell).removesuffix("**")
    return key_expr.startswith(prefix) and len(key_expr) > len(prefix)
