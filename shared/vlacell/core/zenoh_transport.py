"""The real network: a Zenoh session behind the :class:`~vlacell.core.transport.Transport` protocol.

The only module that uses Zenoh's session API. Threading: Zenoh calls subscriber and liveliness callbacks on
its own threads; they only forward ``(key, payload, encoding)`` to the bus's callback, which never raises.
"""

from __future__ import annotations

import logging
from typing import Any

import zenoh

from vlacell.contracts.topics import Congestion, Priority, QoS
from vlacell.core.settings import BusSettings, ZenohMode
from vlacell.core.transport import (
    Declared,
    OversizeCallback,
    PresenceCallback,
    SampleCallback,
    TransportError,
)

log = logging.getLogger(__name__)

_CONGESTION = {Congestion.DROP: zenoh.CongestionControl.DROP, Congestion.BLOCK: zenoh.CongestionControl.BLOCK}
_PRIORITY = {
    Priority.REAL_TIME: zenoh.Priority.REAL_TIME,
    Priority.INTERACTIVE_HIGH: zenoh.Priority.INTERACTIVE_HIGH,
    Priority.INTERACTIVE_LOW: zenoh.Priority.INTERACTIVE_LOW,
    Priority.DATA_HIGH: zenoh.Priority.DATA_HIGH,
    Priority.DATA: zenoh.Priority.DATA,
    Priority.DATA_LOW: zenoh.Priority.DATA_LOW,
    Priority.BACKGROUND: zenoh.Priority.BACKGROUND,
}


class _Handle:
    """A declared Zenoh entity; ``undeclare`` is idempotent and never raises."""

    def __init__(self, entity: Any) -> None:
        self._entity = entity

    def undeclare(self) -> None:
        entity, self._entity = self._entity, None
        if entity is not None:
            try:
                entity.undeclare()
            except zenoh.ZError as exc:  # the session closed first: nothing left to withdraw
                log.debug("undeclare after close", extra={"error": str(exc)})


class ZenohPublisher:
    """A declared Zenoh publisher (see :class:`~vlacell.core.transport.TransportPublisher`)."""

    def __init__(self, key: str, zpub: Any) -> None:
        self.key = key
        self._zpub = zpub
        self._encodings: dict[str, zenoh.Encoding] = {}

    def put(self, payload: bytes | bytearray | memoryview, encoding: str) -> None:
        if self._zpub is None:
            raise TransportError(f"publisher on {self.key} is closed")
        enc = self._encodings.get(encoding)
        if enc is None and encoding:
            enc = self._encodings[encoding] = zenoh.Encoding(encoding)
        try:
            self._zpub.put(bytes(payload) if isinstance(payload, memoryview) else payload, encoding=enc)
        except zenoh.ZError as exc:
            raise TransportError(f"publishing on {self.key} failed: {exc}") from exc

    def matching(self) -> bool:
        if self._zpub is None:
            return False
        try:
            return bool(self._zpub.matching_status.matching)
        except zenoh.ZError:
            return False

    def undeclare(self) -> None:
        zpub, self._zpub = self._zpub, None
        if zpub is not None:
            _Handle(zpub).undeclare()


class ZenohTransport:
    """One Zenoh session opened from :class:`~vlacell.core.settings.BusSettings`.

    ``identity``: the certificate presented when the settings have credentials (the bus's service name);
    ``cell``: the cell whose access control a router or peer enforces then."""

    def __init__(
        self, settings: BusSettings, *, identity: str | None = None, cell: str | None = None
    ) -> None:
        self.settings = settings
        self.identity = settings.identity or identity
        self.cell = cell
        self._session: Any = None
        self._zid = ""

    @property
    def zid(self) -> str:
        return self._zid

    @property
    def is_open(self) -> bool:
        return self._session is not None and not self._session.is_closed()

    def open(self) -> None:
        if self._session is not None:
            raise TransportError("session already open")
        try:
            config = self.settings.zenoh_config(identity=self.identity, cell=self.cell)
        except ValueError as exc:  # credentials missing for this identity
            raise TransportError(str(exc)) from exc
        try:
            self._session = zenoh.open(config)
        except zenoh.ZError as exc:
            raise TransportError(f"cannot open Zenoh session ({self.settings.mode.value}): {exc}") from exc
        self._zid = str(self._session.zid())

    def close(self) -> None:
        session, self._session = self._session, None
        if session is not None:
            session.close()

    def _require(self) -> Any:
        if self._session is None:
            raise TransportError("session is not open")
        return self._session

    def linked(self) -> bool:
        if not self.is_open:
            return False
        if not self.settings.connect and self.settings.mode is not ZenohMode.CLIENT:
            return True
        info = self._session.info
        return bool(info.routers_zid() or info.peers_zid())

    def declare_publisher(self, key: str, encoding: str, qos: QoS) -> ZenohPublisher:
        try:
            zpub = self._require().declare_publisher(
                key,
                encoding=zenoh.Encoding(encoding) if encoding else None,
                congestion_control=_CONGESTION[qos.congestion],
                priority=_PRIORITY[qos.priority],
                express=qos.express,
            )
        except zenoh.ZError as exc:
            raise TransportError(f"cannot declare a publisher on {key}: {exc}") from exc
        return ZenohPublisher(key, zpub)

    def declare_subscriber(
        self,
        key_expr: str,
        callback: SampleCallback,
        max_bytes: int | None = None,
        oversize: OversizeCallback | None = None,
    ) -> Declared:
        def on_sample(sample: zenoh.Sample) -> None:
            payload = sample.payload
            if max_bytes is not None and len(payload) > max_bytes:  # refused before the copy (9 ms for 7 MB)
                if oversize is not None:
                    oversize(str(sample.key_expr), len(payload), str(sample.encoding))
                return
            callback(str(sample.key_expr), payload.to_bytes(), str(sample.encoding))

        try:
            return _Handle(self._require().declare_subscriber(key_expr, on_sample))
        except zenoh.ZError as exc:
            raise TransportError(f"cannot subscribe to {key_expr}: {exc}") from exc

    def declare_token(self, key: str) -> Declared:
        return _Handle(self._require().liveliness().declare_token(key))

    def declare_presence_subscriber(self, key_expr: str, callback: PresenceCallback) -> Declared:
        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        liveliness = self._require().liveliness()
        return _Handle(liveliness.declare_subscriber(key_expr, on_sample, history=True))
