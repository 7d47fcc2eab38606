"""Reading episode files back: typed messages in log-time order, complete or crashed files alike.

A complete file (footer and summary present, see :func:`is_complete`) is read with mcap's seeking reader
through its chunk index. A file without a valid footer (the writer was killed, the disk filled up, the file was
cut) is read by :func:`scan`: it walks the top-level records, keeps every complete chunk and stops at the
first record that runs past the end of the file. The tail is found by size, not by catching what mcap's
``StreamReader`` raises on a short read (that is ``EndOfFile`` or ``struct.error`` depending on where the cut
falls, and a cut record is otherwise parsed from partial bytes). A complete chunk that fails to decompress or
parse (torn write after a power cut) also ends the readable part; :attr:`EpisodeFile.truncated_reason` and a
warning say so. Everything else (not an MCAP file, a damaged complete file) raises :class:`RecordingError`.

Images come back in their frames (:func:`vlacell.mcap.convert.reconstruct`), so a replayed message equals
the published one. Nothing here keeps a file open between calls; an :class:`EpisodeFile` may be read from one
thread at a time per iterator (each :meth:`EpisodeFile.iter_messages` opens its own handle).
"""

from __future__ import annotations

import heapq
import io
import logging
import os
import struct
import zlib
from collections.abc import Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, Final

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, McapRecord, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import breakup_chunk

from vlacell.contracts.messages.base import Message, SchemaError
from vlacell.contracts.messages.codec import DecodeError, encode, encoding_of
from vlacell.mcap.convert import ImageData, ImageLookup, decode_image, reconstruct
from vlacell.mcap.schemas import (
    META_ENCODING,
    META_KEY,
    META_SCHEMA,
    META_VERSION,
    ROLE,
    ROLE_IMAGE,
    ROLE_PRIMARY,
    ROLE_RAW,
)

log = logging.getLogger(__name__)

MAGIC: Final = b"\x89MCAP0\r\n"
_RECORD_HEAD: Final = struct.Struct("<BQ")
_FOOTER: Final = struct.Struct("<BQQQI")  # opcode, length (20), summary start, summary offset start, crc
#: what mcap raises while parsing a complete record that is damaged inside
DAMAGE_ERRORS: Final = (McapError, ValueError, struct.error, zstandard.ZstdError, UnicodeDecodeError)


class RecordingError(Exception):
    """An episode file cannot be read: missing, not MCAP, damaged, or holding a message this process cannot
    decode. The message names the file; ``path`` holds it."""

    def __init__(self, path: Path, reason: str) -> None:
        super().__init__(f"{path}: {reason}")
        self.path = path


@dataclass(frozen=True)
class Recorded:
    """One recorded bus message, as it was received.

    - ``key``: the Zenoh key it was published on;
    - ``log_time_ns``: when the recorder received it (ns);
    - ``publish_time_ns``: its ``header.stamp_ns`` (the receive time for raw messages);
    - ``message``: the typed message, equal to what was published (None for a raw message);
    - ``payload``: the bytes received, for a raw message (None for a typed one);
    - ``encoding``: its Zenoh encoding.
    """

    key: str
    log_time_ns: int
    publish_time_ns: int
    message: Message | None
    payload: bytes | None
    encoding: str

    def wire_payload(self) -> bytes:
        """The payload to republish: the encoded message, or the raw bytes."""
        if self.message is not None:
            return encode(self.message)
        assert self.payload is not None
        return self.payload


@dataclass(frozen=True)
class ChunkRef:
    """Where one complete chunk record lies (``offset`` of its opcode byte, ``length`` of its body)."""

    offset: int
    length: int
    start_ns: int
    end_ns: int


@dataclass
class Scan:
    """What :func:`scan` found in a file read front to back."""

    path: Path
    size: int
    complete: bool
    reason: str
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: list[Metadata] = field(default_factory=list)
    chunks: list[ChunkRef] = field(default_factory=list)
    counts: dict[int, int] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    #: offset just past the last complete record read
    valid_end: int = 0


def is_complete(path: Path) -> bool:
    """True if ``path`` is a finished MCAP file: magic at both ends, a footer pointing at a summary whose CRC
    matches. False for anything else (unfinished, cut, not MCAP, missing)."""
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            footer_at = size - len(MAGIC) - _FOOTER.size
            if footer_at < len(MAGIC) or f.read(len(MAGIC)) != MAGIC:
                return False
            f.seek(footer_at)
            tail = f.read(_FOOTER.size + len(MAGIC))
            opcode, length, summary_start, _, crc = _FOOTER.unpack(tail[: _FOOTER.size])
            if tail[_FOOTER.size :] != MAGIC or opcode != Opcode.FOOTER or length != _FOOTER.size - 9:
                return False
            if not len(MAGIC) <= summary_start < footer_at:
                return False
            if crc != 0:
                f.seek(summary_start)
                summary = f.read(footer_at - summary_start)
                return bool(zlib.crc32(tail[: _FOOTER.size - 4], zlib.crc32(summary)) == crc)
            return True
    except OSError:
        return False


def _parse(record_type: type[McapRecord], body: bytes) -> McapRecord:
    record: McapRecord = record_type.read(ReadDataStream(io.BytesIO(body)))  # type: ignore[attr-defined]
    return record


def read_chunk(f: BinaryIO, ref: ChunkRef) -> list[McapRecord]:
    """The records inside one chunk (schemas, channels, messages), CRC checked. Raises the ``DAMAGE_ERRORS`` errors."""
    f.seek(ref.offset + _RECORD_HEAD.size)
    chunk = _parse(Chunk, f.read(ref.length))
    assert isinstance(chunk, Chunk)
    return breakup_chunk(chunk, validate_crc=True)


def scan(path: Path) -> Scan:
    """Walk ``path``'s records front to back, collecting channels, metadata and every complete chunk.

    Stops at the footer or data end (``complete`` tells which), at the end of the file, at a record that runs
    past it, or at a complete chunk that is damaged (``reason`` says which). Raises :class:`RecordingError` if
    the file is missing, empty, not MCAP, or holds unchunked messages (this recorder never writes them).
    """
    try:
        f = open(path, "rb")  # noqa: SIM115 (closed below)
    except OSError as exc:
        raise RecordingError(path, f"cannot open: {exc.strerror or exc}") from exc
    with f:
        size = os.fstat(f.fileno()).st_size
        head = f.read(len(MAGIC))
        if head != MAGIC:
            what = "empty file" if size == 0 else f"bad magic {head[:8]!r}"
            raise RecordingError(path, f"not an MCAP file ({what})")
        result = Scan(path=path, size=size, complete=False, reason="", valid_end=len(MAGIC))
        pos = len(MAGIC)
        first = True
        while True:
            head = f.read(_RECORD_HEAD.size)
            if not head:
                result.reason = f"no footer: the file ends after a complete record at byte {pos}"
                break
            if len(head) < _RECORD_HEAD.size:
                result.reason = f"cut inside a record header at byte {pos}"
                break
            opcode, length = _RECORD_HEAD.unpack(head)
            if first and opcode != Opcode.HEADER:
                raise RecordingError(path, f"not an MCAP file (first record has opcode {opcode:#x})")
            first = False
            if pos + _RECORD_HEAD.size + length > size:
                result.reason = (
                    f"cut inside a {_opname(opcode)} record at byte {pos} "
                    f"({length} bytes long, {size - pos - _RECORD_HEAD.size} present)"
                )
                break
            if opcode in (Opcode.FOOTER, Opcode.DATA_END):
                result.complete = opcode == Opcode.FOOTER
                result.reason = "complete" if result.complete else "the summary after the data end is cut"
                result.valid_end = pos + _RECORD_HEAD.size + length
                break
            if opcode == Opcode.MESSAGE:
                raise RecordingError(path, f"unchunked message at byte {pos}: not a vlacell recording")
            try:
                _scan_record(f, opcode, length, pos, result)
            except DAMAGE_ERRORS as exc:
                result.reason = f"damaged {_opname(opcode)} record at byte {pos}: {exc}"
                log.warning("%s: %s; %d bytes after it ignored", path, result.reason, size - pos)
                break
            pos += _RECORD_HEAD.size + length
            result.valid_end = pos
            f.seek(pos)
    return result


def _scan_record(f: BinaryIO, opcode: int, length: int, pos: int, result: Scan) -> None:
    """Add one complete record to ``result``; all or nothing (raises ``DAMAGE_ERRORS`` if it is damaged)."""
    if opcode == Opcode.CHUNK:
        records = read_chunk(f, ChunkRef(offset=pos, length=length, start_ns=0, end_ns=0))
    elif opcode in (Opcode.METADATA, Opcode.SCHEMA, Opcode.CHANNEL):
        kind = {Opcode.METADATA: Metadata, Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel}[Opcode(opcode)]
        records = [_parse(kind, f.read(length))]
    else:
        return  # indexes, attachments, unknown records: not needed
    staged = Scan(result.path, result.size, False, "", dict(result.schemas), dict(result.channels))
    staged.counts = dict(result.counts)
    times: list[int] = []
    for record in records:
        _collect(record, staged, times)
    result.schemas, result.channels, result.counts = staged.schemas, staged.channels, staged.counts
    result.metadata.extend(staged.metadata)
    if times:
        low, high = min(times), max(times)
        result.chunks.append(ChunkRef(pos, length, low, high))
        result.start_ns = low if result.start_ns is None else min(result.start_ns, low)
        result.end_ns = high if result.end_ns is None else max(result.end_ns, high)


def _collect(record: McapRecord, result: Scan, times: list[int]) -> None:
    if isinstance(record, Schema):
        result.schemas[record.id] = record
    elif isinstance(record, Channel):
        if record.schema_id != 0 and record.schema_id not in result.schemas:
            raise McapError(f"channel {record.topic!r} refers to unknown schema {record.schema_id}")
        result.channels[record.id] = record
    elif isinstance(record, McapMessage):
        if record.channel_id not in result.channels:
            raise McapError(f"message on unknown channel {record.channel_id}")
        result.counts[record.channel_id] = result.counts.get(record.channel_id, 0) + 1
        times.append(record.log_time)
    elif isinstance(record, Metadata):
        result.metadata.append(record)


def _opname(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower()
    except ValueError:
        return f"unknown ({opcode:#x})"


def is_replayed_channel(channel: Channel) -> bool:
    """True for the channels replay and export read: typed (primary) and raw ones (and foreign ones)."""
    return channel.metadata.get(ROLE, ROLE_RAW) in (ROLE_PRIMARY, ROLE_RAW)


class EpisodeFile:
    """One episode file, opened for reading. Raises :class:`RecordingError` for a file that is missing, not
    MCAP, or damaged beyond its tail.

    - ``metadata``: metadata records by name (the last one wins if a name repeats);
    - ``truncated``: True when the file had no valid footer and was read by :func:`scan` (a crash);
      ``truncated_reason`` then says where it ends.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.truncated_reason: str | None = None
        if is_complete(self.path):
            self._open_complete()
        else:
            self._scan: Scan | None = scan(self.path)
            self.truncated_reason = self._scan.reason
            self._adopt(self._scan.channels, self._scan.schemas, self._scan.metadata, self._scan.counts)
            self._start = self._scan.start_ns or 0
            self._end = self._scan.end_ns or 0
        self.truncated = self._scan is not None

    def _open_complete(self) -> None:
        self._scan = None
        try:
            with open(self.path, "rb") as f:
                reader = make_reader(f)
                summary = reader.get_summary()
                metadata = list(reader.iter_metadata())
        except (OSError, *DAMAGE_ERRORS) as exc:
            raise RecordingError(self.path, f"cannot read the summary: {exc}") from exc
        if summary is None or summary.statistics is None:
            raise RecordingError(self.path, "the summary has no statistics: not a vlacell recording")
        stats = summary.statistics
        self._adopt(summary.channels, summary.schemas, metadata, dict(stats.channel_message_counts))
        self._start, self._end = (stats.message_start_time, stats.message_end_time)
        if stats.message_count == 0:
            self._start = self._end = 0

    def _adopt(
        self,
        channels: dict[int, Channel],
        schemas: dict[int, Schema],
        metadata: list[Metadata],
        counts: dict[int, int],
    ) -> None:
        self._channels = dict(channels)
        self._schemas = dict(schemas)
        self._counts = counts
        self.metadata: dict[str, dict[str, str]] = {m.name: dict(m.metadata) for m in metadata}

    @property
    def start_ns(self) -> int:
        """Log time of the first message (ns; 0 for an empty file)."""
        return self._start

    @property
    def end_ns(self) -> int:
        """Log time of the last message (ns; 0 for an empty file)."""
        return self._end

    @property
    def duration_ns(self) -> int:
        """``end_ns - start_ns``."""
        return self._end - self._start

    def topics(self) -> dict[str, int]:
        """Message count per recorded Zenoh key (typed and raw messages; images and views are not counted)."""
        out: dict[str, int] = {}
        for cid, channel in self._channels.items():
            if is_replayed_channel(channel):
                out[channel.topic] = out.get(channel.topic, 0) + self._counts.get(cid, 0)
        return out

    def key_schemas(self) -> dict[str, str]:
        """The vlacell schema name recorded on each key that carries typed messages."""
        return {
            channel.topic: channel.metadata[META_SCHEMA]
            for channel in self._channels.values()
            if channel.metadata.get(ROLE) == ROLE_PRIMARY and META_SCHEMA in channel.metadata
        }

    def iter_messages(
        self,
        keys: Collection[str] | None = None,
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> Iterator[Recorded]:
        """The recorded messages in log-time order (file order among equal times), images put back.

        ``keys`` keeps only those Zenoh keys; ``start_ns <= log_time_ns <= end_ns`` where given. Raises
        :class:`RecordingError` if a message cannot be reconstructed (unknown schema version, missing image,
        damaged chunk), ``ValueError`` if ``start_ns > end_ns``.
        """
        if start_ns is not None and end_ns is not None and start_ns > end_ns:
            raise ValueError(f"start_ns {start_ns} is after end_ns {end_ns}")
        wanted = {
            cid
            for cid, ch in self._channels.items()
            if is_replayed_channel(ch) and (keys is None or ch.topic in keys)
        }
        images = {
            cid
            for cid, ch in self._channels.items()
            if ch.metadata.get(ROLE) == ROLE_IMAGE and (keys is None or ch.metadata.get(META_KEY) in keys)
        }
        if not wanted:
            return
        ids = wanted | images
        if self._scan is None:
            stream = self._iter_complete(ids, start_ns, end_ns)
        else:
            stream = self._iter_scanned(self._scan, ids, start_ns, end_ns)
        yield from self._assemble(stream, wanted)

    def _iter_complete(
        self, ids: set[int], start_ns: int | None, end_ns: int | None
    ) -> Iterator[tuple[Channel, McapMessage]]:
        topics = sorted({self._channels[cid].topic for cid in ids})
        try:
            with open(self.path, "rb") as f:
                reader = make_reader(f)
                for _, channel, message in reader.iter_messages(
                    topics=topics, starting_at=start_ns, ending_at=end_ns, log_time_order=True
                ):
                    if channel.id in ids:
                        yield channel, message
        except (OSError, *DAMAGE_ERRORS) as exc:
            raise RecordingError(self.path, f"cannot read messages: {exc}") from exc

    def _iter_scanned(
        self, result: Scan, ids: set[int], start_ns: int | None, end_ns: int | None
    ) -> Iterator[tuple[Channel, McapMessage]]:
        low = start_ns if start_ns is not None else 0
        high = end_ns if end_ns is not None else 2**64
        # a merge like mcap's seeking reader: chunks enter the heap at their first log time, their messages
        # when the chunk is reached; (time, chunk offset, index in chunk) orders it, -1 puts a chunk first
        heap: list[tuple[int, int, int, ChunkRef | McapMessage]] = [
            (ref.start_ns, ref.offset, -1, ref)
            for ref in result.chunks
            if ref.end_ns >= low and ref.start_ns <= high
        ]
        heapq.heapify(heap)
        try:
            with open(self.path, "rb") as f:
                while heap:
                    _, offset, _, item = heapq.heappop(heap)
                    if isinstance(item, ChunkRef):
                        for index, record in enumerate(read_chunk(f, item)):
                            if (
                                isinstance(record, McapMessage)
                                and record.channel_id in ids
                                and low <= record.log_time <= high
                            ):
                                heapq.heappush(heap, (record.log_time, offset, index, record))
                    else:
                        yield result.channels[item.channel_id], item
        except (OSError, *DAMAGE_ERRORS) as exc:
            raise RecordingError(self.path, f"cannot read messages: {exc}") from exc

    def _assemble(
        self, stream: Iterator[tuple[Channel, McapMessage]], wanted: set[int]
    ) -> Iterator[Recorded]:
        pending: dict[tuple[str, int], tuple[str, bytes]] = {}
        now: int | None = None

        def image(topic: str, sequence: int) -> ImageData:
            schema_name, data = pending.pop((topic, sequence))
            return decode_image(schema_name, data)

        for channel, message in stream:
            if message.log_time != now:
                pending.clear()  # images share their primary's log time: older ones are orphans
                now = message.log_time
            role = channel.metadata.get(ROLE, ROLE_RAW)
            if role == ROLE_IMAGE:
                schema = self._schemas.get(channel.schema_id)
                pending[(channel.topic, message.sequence)] = (schema.name if schema else "", message.data)
            elif channel.id not in wanted:
                continue
            elif role == ROLE_PRIMARY:
                yield self._typed(channel, message, image)
            else:
                encoding = channel.metadata.get(META_ENCODING, channel.message_encoding)
                yield Recorded(
                    channel.topic, message.log_time, message.publish_time, None, message.data, encoding
                )

    def _typed(self, channel: Channel, message: McapMessage, image: ImageLookup) -> Recorded:
        schema = channel.metadata.get(META_SCHEMA, "")
        version = channel.metadata.get(META_VERSION, "")
        try:
            typed = reconstruct(schema, int(version), message.data, image)
        except (SchemaError, DecodeError, ValueError) as exc:
            raise RecordingError(
                self.path,
                f"cannot reconstruct the {schema} v{version} on {channel.topic} "
                f"logged at {message.log_time}: {exc}",
            ) from exc
        return Recorded(
            channel.topic, message.log_time, message.publish_time, typed, None, encoding_of(type(typed))
        )


def open_episode(path: Path) -> EpisodeFile:
    """Open an episode file for reading (see :class:`EpisodeFile`)."""
    return EpisodeFile(path)
