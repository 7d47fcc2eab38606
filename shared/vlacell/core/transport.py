"""What the bus needs from a network: the seam between :class:`~vlacell.core.bus.Bus` and Zenoh.

Two implementations: :class:`~vlacell.core.zenoh_transport.ZenohTransport` (the real network, the only module
that talks to Zenoh's session API) and :class:`~vlacell.core.memory.MemoryTransport` (every bus of one process
on an in-memory network, for service logic tests in milliseconds). The bus does everything else (encoding,
decoding, validation, counters, the bridge into asyncio, presence) the same way on both.

Delivery contract: a subscriber callback is called with ``(key, payload, encoding)`` for every matching
publication, on the transport's delivery thread (Zenoh: one of its threads; memory: the publisher's thread,
synchronously inside ``put``). ``payload`` is valid for as long as the callee keeps a reference to it; callbacks
must be quick and must not block. A transport never raises into a publisher because of a subscriber.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

from vlacell.contracts.topics import QoS

#: ``callback(key, payload, encoding)``: one delivered publication
SampleCallback = Callable[[str, bytes, str], None]
#: ``oversize(key, size_bytes, encoding)``: a publication refused for its size before it was copied
OversizeCallback = Callable[[str, int, str], None]
#: ``callback(key, alive)``: a liveliness token appeared (True) or vanished (False)
PresenceCallback = Callable[[str, bool], None]


class TransportError(RuntimeError):
    """The transport refused an operation (cannot open, closed session, bad key expression)."""


class Declared(Protocol):
    """Something declared on the network that can be withdrawn (subscriber, token). ``undeclare`` is idempotent."""

    def undeclare(self) -> None: ...


class TransportPublisher(Protocol):
    """A declared publisher of one key."""

    def put(self, payload: bytes | bytearray | memoryview, encoding: str) -> None:
        """Send ``payload``; may wait under congestion control BLOCK. Raises :class:`TransportError`."""
        ...

    def matching(self) -> bool:
        """Whether at least one subscriber anywhere on the network matches this publisher's key right now."""
        ...

    def undeclare(self) -> None: ...


class Transport(Protocol):
    """One process's membership of a network (a Zenoh session, or a member of a memory network)."""

    @property
    def zid(self) -> str:
        """This member's id on the network (unique)."""
        ...

    @property
    def is_open(self) -> bool: ...

    def open(self) -> None:
        """Join the network (blocking; call it off the event loop). Raises :class:`TransportError`."""
        ...

    def close(self) -> None:
        """Leave the network; everything declared is withdrawn (blocking, idempotent)."""
        ...

    def linked(self) -> bool:
        """Whether this member reaches the network it was told to join (a router or peer when it must)."""
        ...

    def declare_publisher(self, key: str, encoding: str, qos: QoS) -> TransportPublisher:
        """A publisher of ``key`` with the publisher half of ``qos`` (congestion, priority, express)."""
        ...

    def declare_subscriber(
        self,
        key_expr: str,
        callback: SampleCallback,
        max_bytes: int | None = None,
        oversize: OversizeCallback | None = None,
    ) -> Declared:
        """Deliver every publication matching ``key_expr`` to ``callback`` (see the module docstring). One larger
        than ``max_bytes`` goes to ``oversize`` instead, without its payload being copied (None: no bound)."""
        ...

    def declare_token(self, key: str) -> Declared:
        """A liveliness token: present on the network until undeclared or this member leaves."""
        ...

    def declare_presence_subscriber(self, key_expr: str, callback: PresenceCallback) -> Declared:
        """Tell ``callback`` about every token matching ``key_expr``: those present now, then every change."""
        ...
