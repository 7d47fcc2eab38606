"""An in-memory network: every :class:`~vlacell.core.bus.Bus` of one process on one :class:`MemoryNetwork`.

For service logic tests that need no second process: the same bus (encoding, decoding, validation, counters,
the bridge into asyncio, presence) over a transport that delivers in the publisher's thread, synchronously
inside ``put``. After ``publisher.put(message)`` returns, every matching subscription holds the message (or its
callback ran), so tests need no sleeps. Matching, tokens and presence follow Zenoh's key-expression rules
(:func:`~vlacell.contracts.topics.key_matches`).

Thread-safe: one lock guards the member tables; callbacks run outside it.

    network = MemoryNetwork()
    bus = Bus(BusSettings(), cell="c", service="robot", transport=network.transport())
"""

from __future__ import annotations

import itertools
import threading
from collections.abc import Callable

from vlacell.contracts.topics import QoS, key_matches
from vlacell.core.transport import OversizeCallback, PresenceCallback, SampleCallback, TransportError


class MemoryNetwork:
    """The shared medium of :class:`MemoryTransport` members. Counts what crossed it (for tests)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._subscribers: dict[int, tuple[str, SampleCallback]] = {}
        self._tokens: dict[int, str] = {}
        self._presence: dict[int, tuple[str, PresenceCallback]] = {}
        self._ids = itertools.count(1)
        self.delivered = 0

    def transport(self) -> MemoryTransport:
        """A new member of this network (closed until :meth:`MemoryTransport.open`)."""
        return MemoryTransport(self)

    # -- used by members -------------------------------------------------------------------------------

    def _next_id(self) -> int:
        return next(self._ids)

    def _subscribe(self, key_expr: str, callback: SampleCallback) -> int:
        with self._lock:
            handle = self._next_id()
            self._subscribers[handle] = (key_expr, callback)
            return handle

    def _unsubscribe(self, handle: int) -> None:
        with self._lock:
            self._subscribers.pop(handle, None)

    def _publish(self, key: str, payload: bytes, encoding: str) -> None:
        with self._lock:
            targets = [cb for pattern, cb in self._subscribers.values() if key_matches(pattern, key)]
            self.delivered += len(targets)
        for callback in targets:
            callback(key, payload, encoding)

    def _matching(self, key: str) -> bool:
        with self._lock:
            return any(key_matches(pattern, key) for pattern, _ in self._subscribers.values())

    def _add_token(self, key: str) -> int:
        with self._lock:
            handle = self._next_id()
            self._tokens[handle] = key
            watchers = [cb for pattern, cb in self._presence.values() if key_matches(pattern, key)]
        for callback in watchers:
            callback(key, True)
        return handle

    def _remove_token(self, handle: int) -> None:
        with self._lock:
            key = self._tokens.pop(handle, None)
            watchers = (
                [cb for pattern, cb in self._presence.values() if key_matches(pattern, key)]
                if key is not None and key not in self._tokens.values()
                else []
            )
        for callback in watchers:
            assert key is not None
            callback(key, False)

    def _watch(self, key_expr: str, callback: PresenceCallback) -> int:
        with self._lock:
            handle = self._next_id()
            self._presence[handle] = (key_expr, callback)
            present = sorted({key for key in self._tokens.values() if key_matches(key_expr, key)})
        for key in present:
            callback(key, True)
        return handle

    def _unwatch(self, handle: int) -> None:
        with self._lock:
            self._presence.pop(handle, None)


class _Declared:
    def __init__(self, withdraw: Callable[[], None]) -> None:
        self._withdraw: Callable[[], None] | None = withdraw

    def undeclare(self) -> None:
        withdraw, self._withdraw = self._withdraw, None
        if withdraw is not None:
            withdraw()


class MemoryPublisher:
    """A publisher of one key on a :class:`MemoryNetwork`."""

    def __init__(self, network: MemoryNetwork, key: str) -> None:
        self._network = network
        self.key = key
        self._open = True

    def put(self, payload: bytes | bytearray | memoryview, encoding: str) -> None:
        if not self._open:
            raise TransportError(f"publisher on {self.key} is closed")
        self._network._publish(self.key, bytes(payload), encoding)

    def matching(self) -> bool:
        return self._open and self._network._matching(self.key)

    def undeclare(self) -> None:
        self._open = False


class MemoryTransport:
    """One member of a :class:`MemoryNetwork` (see :class:`~vlacell.core.transport.Transport`)."""

    def __init__(self, network: MemoryNetwork) -> None:
        self._network = network
        self._zid = f"mem{network._next_id():04d}"
        self._open = False
        self._declared: list[_Declared] = []

    @property
    def zid(self) -> str:
        return self._zid

    @property
    def is_open(self) -> bool:
        return self._open

    def open(self) -> None:
        if self._open:
            raise TransportError("session already open")
        self._open = True

    def close(self) -> None:
        self._open = False
        for declared in reversed(self._declared):
            declared.undeclare()
        self._declared.clear()

    def linked(self) -> bool:
        return self._open

    def _require(self) -> MemoryNetwork:
        if not self._open:
            raise TransportError("session is not open")
        return self._network

    def _keep(self, declared: _Declared) -> _Declared:
        self._declared.append(declared)
        return declared

    def declare_publisher(self, key: str, encoding: str, qos: QoS) -> MemoryPublisher:
        return MemoryPublisher(self._require(), key)

    def declare_subscriber(
        self,
        key_expr: str,
        callback: SampleCallback,
        max_bytes: int | None = None,
        oversize: OversizeCallback | None = None,
    ) -> _Declared:
        network = self._require()
        deliver = callback
        if max_bytes is not None:
            bound = max_bytes

            def deliver(key: str, payload: bytes, encoding: str) -> None:
                if len(payload) > bound:
                    if oversize is not None:
                        oversize(key, len(payload), encoding)
                    return
                callback(key, payload, encoding)

        handle = network._subscribe(key_expr, deliver)
        return self._keep(_Declared(lambda: network._unsubscribe(handle)))

    def declare_token(self, key: str) -> _Declared:
        network = self._require()
        handle = network._add_token(key)
        return self._keep(_Declared(lambda: network._remove_token(handle)))

    def declare_presence_subscriber(self, key_expr: str, callback: PresenceCallback) -> _Declared:
        network = self._require()
        handle = network._watch(key_expr, callback)
        return self._keep(_Declared(lambda: network._unwatch(handle)))
