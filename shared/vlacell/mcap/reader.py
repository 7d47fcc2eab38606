"""Reading MCAP files: every valid file the specification allows, damaged ones as far as they are sound.

One front-to-back walk (:func:`scan`) over the top-level records builds the file's index, with the official
``mcap`` record parsers (chunks decompressed and CRC-checked by ``mcap.stream_reader.breakup_chunk``): the
header, schemas and channels wherever they are declared (top level or inside chunks; a summary only repeats
them), every chunk and unchunked message with its log-time range, attachments (CRC-checked), metadata records,
and the data-section and summary CRCs. A file may have no summary, no index, no statistics; messages may be
chunked or not; chunks compressed with zstd, lz4 or not at all. What does not check out is reported, never
guessed:

- a chunk (or attachment) whose CRC fails or that does not decompress is *damaged*: the damage is listed naming
  it (ordinal and byte offset) and its messages are skipped; reading goes on with the next record;
- a record that runs past the end of the file, or garbage where a record should be, ends the readable part (a
  *cut* file, typically a crashed writer): :attr:`Scan.stop` says where;
- a file that does not begin with the MCAP magic and a header record is not MCAP (:class:`RecordingError`).

:class:`EpisodeFile` serves the messages in log-time order (file order among equal times), vlacell images put
back into their frames (:func:`vlacell.mcap.convert.reconstruct`); a foreign file's messages come back raw with
their channel's encoding. Nothing here keeps a file open between calls; each :meth:`EpisodeFile.iter_messages`
opens its own handle (one thread per iterator).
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
from mcap.records import Attachment, Channel, Chunk, DataEnd, Footer, Header, McapRecord, Metadata, Schema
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
#: what parsing a complete record that is damaged inside raises (mcap, decompression, struct layout)
DAMAGE_ERRORS: Final = (
    McapError,
    ValueError,
    struct.error,
    zstandard.ZstdError,
    UnicodeDecodeError,
    RuntimeError,  # lz4.frame reports a corrupt frame as a RuntimeError
    EOFError,
    IndexError,
    KeyError,
)
#: what vlacell's recorder writes into the header's library field (its files may be marked ``crashed``)
VLACELL_LIBRARY_PREFIX: Final = "vlacell"
#: the biggest record read into memory (a larger length is damage, not a reason to allocate)
MAX_RECORD_BYTES: Final = 1 << 32


class RecordingError(Exception):
    """A file cannot be read: missing, not MCAP, or holding a message this process cannot decode. The message
    names the file; ``path`` holds it."""

    def __init__(self, path: Path, reason: str) -> None:
        super().__init__(f"{path}: {reason}")
        self.path = path


@dataclass(frozen=True)
class Recorded:
    """One recorded message.

    - ``key``: the channel's topic (for vlacell: the Zenoh key it was published on);
    - ``log_time_ns`` / ``publish_time_ns``: the record's times (ns);
    - ``message``: the typed vlacell message, equal to what was published (None for a raw or foreign one);
    - ``payload``: the bytes recorded, for a raw or foreign message (None for a typed one);
    - ``encoding``: its Zenoh encoding (vlacell) or the channel's message encoding (foreign).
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
    """One sound chunk record: where it lies (``offset`` of its opcode byte, ``length`` of its body), its
    log-time range and its ordinal among the file's chunks (0 first)."""

    offset: int
    length: int
    start_ns: int
    end_ns: int
    ordinal: int = 0


@dataclass(frozen=True)
class MessageRef:
    """One unchunked message record."""

    offset: int
    length: int
    log_time_ns: int
    channel_id: int


@dataclass(frozen=True)
class AttachmentInfo:
    """One attachment record: what it is and whether its CRC holds (None: it carries none)."""

    name: str
    media_type: str
    log_time_ns: int
    size: int
    offset: int
    length: int
    crc_ok: bool | None


@dataclass(frozen=True)
class Damage:
    """Something in the file that does not check out, at ``offset``: ``what`` names it."""

    offset: int
    what: str


@dataclass
class Scan:
    """What :func:`scan` found, walking the file front to back."""

    path: Path
    size: int
    profile: str = ""
    library: str = ""
    #: the footer and the closing magic were reached: the file is whole
    complete: bool = False
    #: the footer points at a summary section
    has_summary: bool = False
    #: why the readable part ended before the footer ("" when it did not)
    stop: str = ""
    damage: list[Damage] = field(default_factory=list)
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: list[Metadata] = field(default_factory=list)
    attachments: list[AttachmentInfo] = field(default_factory=list)
    chunks: list[ChunkRef] = field(default_factory=list)
    messages: list[MessageRef] = field(default_factory=list)
    counts: dict[int, int] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    #: offset just past the last sound record read
    valid_end: int = 0
    chunk_count: int = 0

    @property
    def sound(self) -> bool:
        """Whole and undamaged: nothing to recover."""
        return self.complete and not self.damage

    @property
    def vlacell(self) -> bool:
        """Written by vlacell's recorder (its header's library), so vlacell may mark it ``crashed``."""
        return self.library.startswith(VLACELL_LIBRARY_PREFIX)

    @property
    def reason(self) -> str:
        """One line on the file's state."""
        if self.stop:
            return self.stop
        if self.damage:
            return f"{len(self.damage)} damaged record(s); first: {self.damage[0].what}"
        return "complete" if self.has_summary else "complete (no summary section)"

    def _times(self, low: int, high: int) -> None:
        self.start_ns = low if self.start_ns is None else min(self.start_ns, low)
        self.end_ns = high if self.end_ns is None else max(self.end_ns, high)


def _parse[R: McapRecord](record_type: type[R], body: bytes) -> R:
    """One record's body parsed with the official parser (a message's needs its length)."""
    stream = ReadDataStream(io.BytesIO(body))
    if record_type is McapMessage:
        message: R = McapMessage.read(stream, len(body))
        return message
    record: R = record_type.read(stream)  # type: ignore[attr-defined]
    return record


def read_chunk(f: BinaryIO, ref: ChunkRef) -> list[McapRecord]:
    """The records inside one chunk (schemas, channels, messages), CRC checked. Raises ``DAMAGE_ERRORS``."""
    f.seek(ref.offset + _RECORD_HEAD.size)
    return breakup_chunk(_parse(Chunk, f.read(ref.length)), validate_crc=True)


def _opname(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower()
    except ValueError:
        return f"unknown ({opcode:#x})"


def scan(path: Path) -> Scan:
    """Walk ``path`` front to back (see the module docstring). Raises :class:`RecordingError` if it is missing,
    unreadable, empty, or not MCAP."""
    path = Path(path)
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
        result = Scan(path=path, size=size, valid_end=len(MAGIC))
        _declared_in_summary(f, result)
        f.seek(len(MAGIC))
        _walk(f, result)
    return result


_FOOTER_BYTES: Final = _RECORD_HEAD.size + 20  # opcode, length, summary start, summary offset start, CRC


def _declared_in_summary(f: BinaryIO, result: Scan) -> None:
    """Schemas and channels from a whole file's summary section, before the walk: a channel declared only in a
    damaged chunk is then still known for the later chunks. Used only where the footer and magic are in place
    and the summary's CRC holds; otherwise the walk alone decides (and reports what is wrong)."""
    end = result.size - len(MAGIC) - _FOOTER_BYTES
    if end <= len(MAGIC):
        return
    f.seek(end)
    tail = f.read(_FOOTER_BYTES + len(MAGIC))
    opcode, length = _RECORD_HEAD.unpack_from(tail)
    if tail[-len(MAGIC) :] != MAGIC or opcode != Opcode.FOOTER or length != 20:
        return
    summary_start, _, summary_crc = struct.unpack_from("<QQI", tail, _RECORD_HEAD.size)
    if not len(MAGIC) < summary_start < end:
        return
    f.seek(summary_start)
    summary = f.read(end - summary_start)
    if summary_crc != 0 and zlib.crc32(tail[: -4 - len(MAGIC)], zlib.crc32(summary)) != summary_crc:
        return
    pos = 0
    while pos + _RECORD_HEAD.size <= len(summary):
        opcode, length = _RECORD_HEAD.unpack_from(summary, pos)
        body = summary[pos + _RECORD_HEAD.size : pos + _RECORD_HEAD.size + length]
        if len(body) < length:
            return
        if opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            try:
                _declare(opcode, body, result)
            except DAMAGE_ERRORS:
                return  # the CRC held, so this is not damage the walk could name: leave it to the walk
        pos += _RECORD_HEAD.size + length


def _walk(f: BinaryIO, result: Scan) -> None:
    size, pos = result.size, len(MAGIC)
    data_crc = zlib.crc32(MAGIC)
    in_summary = False
    first = True
    while True:
        head = f.read(_RECORD_HEAD.size)
        if not head:
            result.stop = f"no footer: the file ends after a complete record at byte {pos}"
            return
        if len(head) < _RECORD_HEAD.size:
            result.stop = f"cut inside a record header at byte {pos}"
            return
        opcode, length = _RECORD_HEAD.unpack(head)
        if first and opcode != Opcode.HEADER:
            raise RecordingError(result.path, f"not an MCAP file (first record has opcode {opcode:#x})")
        if pos + _RECORD_HEAD.size + length > size or length > MAX_RECORD_BYTES:
            what = _opname(opcode)
            result.stop = (f"cut inside a {what} record at byte {pos} ({length} bytes long, "
                           f"{max(0, size - pos - _RECORD_HEAD.size)} present)")  # fmt: skip
            return
        body = f.read(length)
        if opcode == Opcode.FOOTER:
            _footer(f, body, pos, result)
            return
        if opcode == Opcode.DATA_END:
            _data_end(body, data_crc, pos, result)
            in_summary = True
        elif not in_summary:
            data_crc = zlib.crc32(body, zlib.crc32(head, data_crc))
        try:
            if first:
                header = _parse(Header, body)
                result.profile, result.library = header.profile, header.library
            elif not in_summary:
                _record(opcode, body, pos, length, result)
            elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):  # the summary repeats them: fill any gaps
                _declare(opcode, body, result)
        except DAMAGE_ERRORS as exc:
            if opcode == Opcode.HEADER:
                raise RecordingError(result.path, f"the header record is damaged: {exc}") from exc
            result.damage.append(Damage(pos, f"damaged {_opname(opcode)} record at byte {pos}: {exc}"))
        first = False
        pos += _RECORD_HEAD.size + length
        result.valid_end = pos


def _declare(opcode: int, body: bytes, result: Scan) -> None:
    if opcode == Opcode.SCHEMA:
        schema = _parse(Schema, body)
        result.schemas.setdefault(schema.id, schema)
    else:
        channel = _parse(Channel, body)
        result.channels.setdefault(channel.id, channel)


def _record(opcode: int, body: bytes, pos: int, length: int, result: Scan) -> None:
    """One data-section record into ``result`` (all or nothing: raises ``DAMAGE_ERRORS`` if damaged)."""
    if opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
        _declare(opcode, body, result)
    elif opcode == Opcode.METADATA:
        result.metadata.append(_parse(Metadata, body))
    elif opcode == Opcode.MESSAGE:
        message = _parse(McapMessage, body)
        if message.channel_id not in result.channels:
            result.damage.append(Damage(pos, f"message at byte {pos}: on channel {message.channel_id}, which no "
                                             "readable record declares; left out"))  # fmt: skip
            return
        result.messages.append(MessageRef(pos, length, message.log_time, message.channel_id))
        result.counts[message.channel_id] = result.counts.get(message.channel_id, 0) + 1
        result._times(message.log_time, message.log_time)
    elif opcode == Opcode.CHUNK:
        ordinal = result.chunk_count
        result.chunk_count += 1
        try:
            records = breakup_chunk(_parse(Chunk, body), validate_crc=True)
        except DAMAGE_ERRORS as exc:
            result.damage.append(Damage(pos, f"chunk {ordinal} at byte {pos}: {exc}"))
            return
        counts: dict[int, int] = {}
        undeclared: dict[int, int] = {}
        times: list[int] = []
        for record in records:
            if isinstance(record, Schema):
                result.schemas.setdefault(record.id, record)
            elif isinstance(record, Channel):
                result.channels.setdefault(record.id, record)
            elif isinstance(record, McapMessage):
                if record.channel_id not in result.channels:
                    undeclared[record.channel_id] = undeclared.get(record.channel_id, 0) + 1
                    continue
                counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
                times.append(record.log_time)
        if undeclared:
            lost = ", ".join(f"{n} on channel {cid}" for cid, n in sorted(undeclared.items()))
            result.damage.append(Damage(pos, f"chunk {ordinal} at byte {pos}: messages on channels no readable "
                                             f"record declares, left out ({lost})"))  # fmt: skip
        for cid, count in counts.items():
            result.counts[cid] = result.counts.get(cid, 0) + count
        if times:
            result.chunks.append(ChunkRef(pos, length, min(times), max(times), ordinal))
            result._times(min(times), max(times))
    elif opcode == Opcode.ATTACHMENT:
        _attachment(body, pos, length, result)
    # message indexes, chunk indexes, statistics, unknown records: not needed to read the file


def _attachment(body: bytes, pos: int, length: int, result: Scan) -> None:
    attachment = _parse(Attachment, body)
    stored = struct.unpack_from("<I", body, len(body) - 4)[0]
    crc_ok: bool | None = None
    if stored != 0:
        crc_ok = zlib.crc32(body[:-4]) == stored
        if not crc_ok:
            result.damage.append(Damage(pos, f"attachment {attachment.name!r} at byte {pos}: CRC mismatch"))
    result.attachments.append(AttachmentInfo(attachment.name, attachment.media_type, attachment.log_time,
                                             len(attachment.data), pos, length, crc_ok))  # fmt: skip


def _data_end(body: bytes, data_crc: int, pos: int, result: Scan) -> None:
    try:
        stored = _parse(DataEnd, body).data_section_crc
    except DAMAGE_ERRORS as exc:
        result.damage.append(Damage(pos, f"damaged data end record at byte {pos}: {exc}"))
        return
    if stored != 0 and stored != data_crc:
        result.damage.append(Damage(pos, f"the data section's CRC does not match (data end at byte {pos})"))


def _footer(f: BinaryIO, body: bytes, pos: int, result: Scan) -> None:
    trailer = f.read(len(MAGIC))
    if trailer != MAGIC:
        result.stop = f"no closing magic after the footer at byte {pos}"
        return
    try:
        footer = _parse(Footer, body)
    except DAMAGE_ERRORS as exc:
        result.stop = f"damaged footer at byte {pos}: {exc}"
        return
    result.complete = True
    result.valid_end = pos + _RECORD_HEAD.size + len(body) + len(MAGIC)
    result.has_summary = footer.summary_start != 0
    if footer.summary_crc != 0 and footer.summary_start != 0:
        if not len(MAGIC) <= footer.summary_start <= pos:
            result.damage.append(
                Damage(pos, f"the footer points at a summary outside the file ({footer.summary_start})")
            )
            return
        f.seek(footer.summary_start)
        covered = f.read(pos - footer.summary_start) + _RECORD_HEAD.pack(Opcode.FOOTER, len(body)) + body[:-4]
        if zlib.crc32(covered) != footer.summary_crc:
            result.damage.append(Damage(footer.summary_start, "the summary section's CRC does not match"))


def is_complete(path: Path) -> bool:
    """True if ``path`` is a whole and sound MCAP file (a footer, every CRC holding). False for anything else
    (unfinished, cut, damaged, not MCAP, missing)."""
    try:
        return scan(path).sound
    except RecordingError:
        return False


def is_replayed_channel(channel: Channel) -> bool:
    """True for the channels replay and export read: typed (primary), raw and foreign ones (not images)."""
    return channel.metadata.get(ROLE, ROLE_RAW) in (ROLE_PRIMARY, ROLE_RAW)


@dataclass(frozen=True)
class ChannelInfo:
    """What ``vlacell mcap info`` shows of one channel."""

    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    count: int
    role: str


class EpisodeFile:
    """One MCAP file, indexed for reading (see the module docstring). Raises :class:`RecordingError` for a file
    that is missing, unreadable or not MCAP.

    - ``metadata``: metadata records by name (the last one wins if a name repeats);
    - ``truncated``: the file has no footer (cut: a crash); ``truncated_reason`` says where it ends;
    - ``damage``: the records that did not check out (their messages are skipped);
    - ``foreign``: not written by vlacell (its channels carry no vlacell roles).
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.scan = scan(self.path)
        s = self.scan
        self.truncated = not s.complete
        self.truncated_reason: str | None = s.stop if self.truncated else None
        self.damage = list(s.damage)
        self._channels = dict(s.channels)
        self._schemas = dict(s.schemas)
        self._counts = dict(s.counts)
        self.metadata: dict[str, dict[str, str]] = {m.name: dict(m.metadata) for m in s.metadata}
        #: messages skipped because an image they reference was in a damaged (or, recovered, dropped) chunk:
        #: "<topic> at <log time>: <why>", filled while iterating
        self.orphans: list[str] = []
        self._start = s.start_ns or 0
        self._end = s.end_ns or 0

    @property
    def foreign(self) -> bool:
        """Whether the file was written by another program than vlacell's recorder."""
        return not self.scan.vlacell and not any(ROLE in c.metadata for c in self._channels.values())

    @property
    def start_ns(self) -> int:
        """Log time of the first message (ns; 0 for a file without messages)."""
        return self._start

    @property
    def end_ns(self) -> int:
        """Log time of the last message (ns; 0 for a file without messages)."""
        return self._end

    @property
    def duration_ns(self) -> int:
        """``end_ns - start_ns``."""
        return self._end - self._start

    def topics(self) -> dict[str, int]:
        """Message count per topic (typed, raw and foreign messages; vlacell's images and views not counted)."""
        out: dict[str, int] = {}
        for cid, channel in self._channels.items():
            if is_replayed_channel(channel):
                out[channel.topic] = out.get(channel.topic, 0) + self._counts.get(cid, 0)
        return out

    def channels(self) -> list[ChannelInfo]:
        """Every channel with its encodings, schema and message count (``vlacell mcap info``)."""
        out = []
        for cid, channel in sorted(self._channels.items()):
            schema = self._schemas.get(channel.schema_id)
            out.append(ChannelInfo(channel.topic, channel.message_encoding, schema.name if schema else "",
                                   schema.encoding if schema else "", self._counts.get(cid, 0),
                                   channel.metadata.get(ROLE, "")))  # fmt: skip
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

        ``keys`` keeps only those topics; ``start_ns <= log_time_ns <= end_ns`` where given. Raises
        :class:`RecordingError` if a vlacell message cannot be reconstructed (unknown schema version, missing
        image) or the file changed since it was indexed, ``ValueError`` if ``start_ns > end_ns``.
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
        yield from self._assemble(self._merged(wanted | images, start_ns, end_ns), wanted)

    def _merged(
        self, ids: set[int], start_ns: int | None, end_ns: int | None
    ) -> Iterator[tuple[Channel, McapMessage]]:
        low = start_ns if start_ns is not None else 0
        high = end_ns if end_ns is not None else 2**64
        s = self.scan
        # a merge like mcap's seeking reader: a chunk enters the heap at its first log time, its messages when
        # it is reached; (time, record offset, index in chunk) orders it, -1 puts a chunk first
        heap: list[tuple[int, int, int, ChunkRef | MessageRef | McapMessage]] = [
            (ref.start_ns, ref.offset, -1, ref)
            for ref in s.chunks
            if ref.end_ns >= low and ref.start_ns <= high
        ]
        heap += [
            (ref.log_time_ns, ref.offset, 0, ref)
            for ref in s.messages
            if ref.channel_id in ids and low <= ref.log_time_ns <= high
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
                    elif isinstance(item, MessageRef):
                        f.seek(item.offset + _RECORD_HEAD.size)
                        yield self._channels[item.channel_id], _parse(McapMessage, f.read(item.length))
                    else:
                        yield self._channels[item.channel_id], item
        except (OSError, *DAMAGE_ERRORS) as exc:
            raise RecordingError(self.path, f"cannot read messages (did the file change?): {exc}") from exc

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
                try:
                    yield self._typed(channel, message, image)
                except RecordingError as exc:
                    if not self._lost_chunks() or not isinstance(exc.__cause__, DecodeError):
                        raise
                    # Its image lay in a chunk that is gone: the message cannot be rebuilt exactly, so it is
                    # left out and reported; everything else of the damaged file still reads.
                    self.orphans.append(f"{channel.topic} at {message.log_time}: {exc.__cause__}")
            else:
                encoding = channel.metadata.get(META_ENCODING, channel.message_encoding)
                yield Recorded(
                    channel.topic, message.log_time, message.publish_time, None, bytes(message.data), encoding
                )

    def _lost_chunks(self) -> bool:
        """Whether chunks of this recording are damaged, or were dropped when it was recovered."""
        return bool(self.damage) or bool(self.metadata.get("vlacell.recovery", {}).get("dropped"))

    def _typed(self, channel: Channel, message: McapMessage, image: ImageLookup) -> Recorded:
        schema = channel.metadata.get(META_SCHEMA, "")
        version = channel.metadata.get(META_VERSION, "")
        try:
            typed = reconstruct(schema, int(version), message.data, image)
        except (SchemaError, DecodeError, ValueError, KeyError) as exc:
            raise RecordingError(
                self.path,
                f"cannot reconstruct the {schema} v{version} on {channel.topic} "
                f"logged at {message.log_time}: {exc}",
            ) from exc
        return Recorded(
            channel.topic, message.log_time, message.publish_time, typed, None, encoding_of(type(typed))
        )


def open_episode(path: Path) -> EpisodeFile:
    """Open an MCAP file for reading (see :class:`EpisodeFile`)."""
    return EpisodeFile(path)
