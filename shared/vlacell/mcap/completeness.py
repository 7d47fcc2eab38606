"""What a recording lacks: gaps in each publisher's sequence numbers.

Streams (``robot.state``, ``camera.frames``, ...) use congestion control DROP, so under load Zenoh may drop
messages before the recorder sees them; the recorder's own queue may drop too. Every vlacell message carries its
publisher's ``header.seq`` (+1 per message of that publisher) and ``header.source``, so the gaps in a
recording are countable: per stream (key expression + source), ``missing`` = the sequence numbers skipped
between the first and the last one recorded. A sequence number lower than the last one is a publisher that
restarted (counted as a restart, not as a gap); an equal one a duplicate.

:class:`GapCounter` is confined to one thread (the recorder's writer thread); :func:`metadata` /
:func:`from_metadata` are the episode file's ``vlacell.completeness`` record, the one place its layout is
defined: ``missing`` (total, decimal), ``streams`` (JSON: ``{"<key> from <source>": {"received", "missing",
"restarts", "duplicates", "first_seq", "last_seq"}}``), ``unreadable`` (payloads without a readable header).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from typing import Any

from vlacell.contracts.messages import DecodeError, Message, peek_header

#: the metadata record's name in an episode file
COMPLETENESS_METADATA = "vlacell.completeness"


@dataclass
class StreamGaps:
    """One publisher's stream in a recording."""

    received: int = 0
    missing: int = 0
    restarts: int = 0
    duplicates: int = 0
    first_seq: int = -1
    last_seq: int = -1


class GapCounter:
    """Counts each stream's gaps from the payloads it is shown (see the module docstring). One thread only."""

    def __init__(self) -> None:
        self.streams: dict[str, StreamGaps] = {}
        self.unreadable = 0

    def observe(self, key: str, payload: bytes | bytearray | memoryview) -> None:
        """Account for one recorded payload of ``key``. Never raises: a payload without a readable header is
        counted as unreadable."""
        try:
            source, seq, _ = peek_header(payload)
        except DecodeError:
            self.unreadable += 1
            return
        self.observe_seq(f"{key} from {source}", seq)

    def observe_message(self, key: str, message: Message | None) -> None:
        """Account for one recorded message of ``key`` already decoded (None: recorded raw, so unreadable)."""
        if message is None:
            self.unreadable += 1
            return
        self.observe_seq(f"{key} from {message.header.source}", message.header.seq)

    def observe_seq(self, stream: str, seq: int) -> None:
        """Account for sequence number ``seq`` of ``stream``."""
        s = self.streams.get(stream)
        if s is None:
            s = self.streams[stream] = StreamGaps(first_seq=seq, last_seq=seq)
        elif seq > s.last_seq:
            s.missing += seq - s.last_seq - 1
            s.last_seq = seq
        elif seq == s.last_seq:
            s.duplicates += 1
        else:  # the publisher started over
            s.restarts += 1
            s.last_seq = seq
        s.received += 1

    @property
    def missing(self) -> int:
        """Messages missing over every stream."""
        return sum(s.missing for s in self.streams.values())

    def metadata(self) -> dict[str, str]:
        """The ``vlacell.completeness`` record."""
        return {
            "missing": str(self.missing),
            "streams": json.dumps({k: asdict(v) for k, v in sorted(self.streams.items())}),
            "unreadable": str(self.unreadable),
        }


@dataclass(frozen=True)
class Completeness:
    """A recording's ``vlacell.completeness`` record, read back."""

    missing: int
    streams: dict[str, StreamGaps]
    unreadable: int

    def summary(self, limit: int = 6) -> str:
        """One line: the total and the streams with gaps, worst first."""
        lacking = sorted(((s.missing, k) for k, s in self.streams.items() if s.missing), reverse=True)
        if not lacking:
            return f"complete: no gaps in {len(self.streams)} streams"
        parts = [f"{k} {m} of {m + self.streams[k].received}" for m, k in lacking[:limit]]
        more = f" (+{len(lacking) - limit} more)" if len(lacking) > limit else ""
        return f"{self.missing} messages missing: " + "; ".join(parts) + more


def from_metadata(record: dict[str, str]) -> Completeness:
    """Parse a ``vlacell.completeness`` record. Raises ``ValueError`` for a malformed one."""
    try:
        streams_raw: Any = json.loads(record["streams"])
        streams = {k: StreamGaps(**v) for k, v in streams_raw.items()}
        return Completeness(int(record["missing"]), streams, int(record.get("unreadable", "0")))
    except (KeyError, TypeError, AttributeError, json.JSONDecodeError) as exc:
        raise ValueError(f"malformed {COMPLETENESS_METADATA} record: {exc}") from exc
