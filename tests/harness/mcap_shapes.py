"""MCAP files in every shape the specification allows, written with the official ``mcap`` writer, and damaged
copies of them, each with the result a correct reader must give (computed with the official stream reader).

A *shape* is a valid file: chunked or not, compressed with none, lz4 or zstd, with or without a summary, index
or statistics, channels declared only inside chunks, attachments and metadata only, or empty. Its content is
foreign to vlacell (ROS-style topics and encodings). A *damage* derives a broken file from a valid one: cut at
an offset, a flipped byte inside a chunk or the summary, or a bad magic.
"""

from __future__ import annotations

import io
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, Footer
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, IndexType, Writer

LIBRARY = "shapes-test-writer 1.0"
T0 = 1_700_000_000_000_000_000
#: (topic, message encoding, schema name, schema encoding, schema data); schema "" = no schema
CHANNELS: tuple[tuple[str, str, str, str, bytes], ...] = (
    ("/chatter", "json", "std_msgs/String", "jsonschema", b'{"type": "object"}'),
    ("/imu", "cdr", "sensor_msgs/msg/Imu", "ros2msg", b"float64[4] orientation"),
    ("/raw_points", "application/octet-stream", "", "", b""),
)
ATTACHMENTS: tuple[tuple[str, str, bytes], ...] = (
    ("calibration.yaml", "text/yaml", b"fx: 600.0\nfy: 600.0\n"),
)
METADATA: tuple[tuple[str, dict[str, str]], ...] = (("robot", {"model": "ur10e", "site": "lab 3"}),)

#: one message: (topic, log time ns, data)
Sent = tuple[str, int, bytes]


def _write_file(folder: Path, name: str, data: bytes) -> Path:
    path = folder / f"{name}.mcap"
    path.write_bytes(data)
    return path


@dataclass(frozen=True)
class Shape:
    """A valid file and what is in it."""

    name: str
    data: bytes
    messages: list[Sent]
    channels: dict[str, tuple[str, str, str]]  # topic -> (message encoding, schema name, schema encoding)
    attachments: list[str]
    metadata: list[str]
    chunked: bool
    summary: bool

    def counts(self) -> dict[str, int]:
        """Messages per declared topic (0 for a channel without messages)."""
        out = dict.fromkeys(self.channels, 0)
        for topic, _, _ in self.messages:
            out[topic] += 1
        return out

    def write(self, folder: Path) -> Path:
        return _write_file(folder, self.name, self.data)


@dataclass(frozen=True)
class Damaged:
    """A broken copy of a shape: its bytes, and the messages a correct reader still gets from it in file order
    (``readable``). ``cut``: the file ends early (no footer); ``damage``: a record inside fails its checks
    (``what`` is a substring of the report naming it); ``not_mcap``: no magic."""

    name: str
    base: Shape
    data: bytes
    readable: list[Sent]
    cut: bool = False
    damage: str = ""
    not_mcap: bool = False

    def write(self, folder: Path) -> Path:
        return _write_file(folder, self.name, self.data)


@dataclass(frozen=True)
class Options:
    chunked: bool = True
    compression: CompressionType = CompressionType.ZSTD
    summary: bool = True
    index: bool = True
    statistics: bool = True
    repeat: bool = True
    messages: int = 40
    attachments: bool = False
    metadata: bool = False
    chunk_size: int = 600
    data_crc: bool = False
    extra: dict[str, Any] = field(default_factory=dict)


def _write(options: Options) -> tuple[bytes, list[Sent]]:
    out = io.BytesIO()
    summary = options.summary
    writer = Writer(
        out,
        chunk_size=options.chunk_size,
        compression=options.compression,
        index_types=IndexType.ALL if (summary and options.index) else IndexType.NONE,
        repeat_channels=summary and options.repeat,
        repeat_schemas=summary and options.repeat,
        use_chunking=options.chunked,
        use_statistics=summary and options.statistics,
        use_summary_offsets=summary,
        enable_data_crcs=options.data_crc,
    )
    writer.start(profile="ros2", library=LIBRARY)
    if options.metadata:
        for name, values in METADATA:
            writer.add_metadata(name, values)
    ids = []
    sent: list[Sent] = []
    if options.messages:
        for topic, encoding, schema_name, schema_encoding, schema_data in CHANNELS:
            schema_id = (
                writer.register_schema(schema_name, schema_encoding, schema_data) if schema_name else 0
            )
            ids.append((topic, writer.register_channel(topic, encoding, schema_id, {"qos": "reliable"})))
        for i in range(options.messages):
            topic, channel_id = ids[i % len(ids)]
            data = f'{{"i": {i}, "pad": "{"x" * (i % 7) * 9}"}}'.encode()
            log_time = T0 + i * 10_000_000
            writer.add_message(
                channel_id, log_time=log_time, data=data, publish_time=log_time + 1, sequence=i
            )
            sent.append((topic, log_time, data))
    if options.attachments:
        for name, media, data in ATTACHMENTS:
            writer.add_attachment(T0, T0 + 5, name, media, data)
    writer.finish()  # type: ignore[no-untyped-call]
    return out.getvalue(), sent


def _shape(name: str, options: Options) -> Shape:
    data, sent = _write(options)
    channels = {t: (e, s, se) for t, e, s, se, _ in CHANNELS} if options.messages else {}
    return Shape(name, data, sent, channels, [a[0] for a in ATTACHMENTS] if options.attachments else [],
                 [m[0] for m in METADATA] if options.metadata else [], options.chunked, options.summary)  # fmt: skip


def shapes() -> list[Shape]:
    """Every valid shape (see the module docstring), several chunks each where chunked."""
    plain = Options(attachments=True, metadata=True)
    return [
        _shape("chunked-zstd", plain),
        _shape("chunked-lz4", Options(compression=CompressionType.LZ4, attachments=True, metadata=True)),
        _shape("chunked-uncompressed", Options(compression=CompressionType.NONE, metadata=True)),
        _shape("chunked-data-crc", Options(data_crc=True, attachments=True)),
        _shape("one-big-chunk", Options(chunk_size=1 << 20)),
        _shape("unchunked", Options(chunked=False, attachments=True, metadata=True)),
        _shape("unchunked-no-summary", Options(chunked=False, summary=False, attachments=True)),
        _shape("chunked-no-index", Options(index=False)),
        _shape("chunked-no-statistics", Options(statistics=False)),
        _shape("chunked-no-summary", Options(summary=False, metadata=True)),
        _shape("channels-only-in-chunks", Options(repeat=False)),
        _shape("attachments-and-metadata-only", Options(messages=0, attachments=True, metadata=True)),
        _shape("empty", Options(messages=0)),
    ]


def stream_messages(data: bytes) -> tuple[list[Sent], bool]:
    """The messages the official stream reader yields from ``data`` (CRCs checked) in file order, and whether
    it read to the end without an error."""
    topics: dict[int, str] = {}
    out: list[Sent] = []
    try:
        for record in StreamReader(io.BytesIO(data), validate_crcs=True).records:
            if isinstance(record, Channel):
                topics[record.id] = record.topic
            elif isinstance(record, McapMessage):
                out.append((topics[record.channel_id], record.log_time, bytes(record.data)))
    except (
        McapError,
        EOFError,
        ValueError,
        KeyError,
        struct.error,
    ):  # the official reader's view of damage
        return out, False
    return out, True


def chunks_of(data: bytes) -> list[tuple[Chunk, list[Sent]]]:
    """Each chunk record of a valid file with the messages inside it (official stream reader)."""
    topics: dict[int, str] = {}
    out: list[tuple[Chunk, list[Sent]]] = []
    for record in StreamReader(io.BytesIO(data), emit_chunks=True).records:
        if isinstance(record, Chunk):
            inside: list[Sent] = []
            for inner in breakup_chunk(record, validate_crc=True):
                if isinstance(inner, Channel):
                    topics[inner.id] = inner.topic
                elif isinstance(inner, McapMessage):
                    inside.append((topics[inner.channel_id], inner.log_time, bytes(inner.data)))
            out.append((record, inside))
        elif isinstance(record, Channel):
            topics[record.id] = record.topic
    return out


def footer_of(data: bytes) -> Footer:
    """The footer record of a valid file."""
    records = list(StreamReader(io.BytesIO(data)).records)
    footer = records[-1]
    assert isinstance(footer, Footer)
    return footer


def cuts(shape: Shape, count: int = 9) -> Iterator[Damaged]:
    """``shape`` cut at ``count`` offsets spread over the file, plus inside the magic, the header and just
    before the closing magic. Readable: what the official stream reader yields before the cut."""
    size = len(shape.data)
    offsets = sorted({5, 12, *(size * k // (count + 1) for k in range(1, count + 1)), size - 10, size - 1})
    for offset in offsets:
        data = shape.data[:offset]
        readable, _ = stream_messages(data)
        if offset < 8:
            yield Damaged(f"{shape.name}-cut-{offset}", shape, data, [], not_mcap=True)
        else:
            yield Damaged(f"{shape.name}-cut-{offset}", shape, data, readable, cut=True)


def flip(data: bytes, offset: int) -> bytes:
    """``data`` with the byte at ``offset`` inverted."""
    return data[:offset] + bytes([data[offset] ^ 0xFF]) + data[offset + 1 :]


def flipped_chunk(shape: Shape, ordinal: int) -> Damaged:
    """One byte inverted in the middle of chunk ``ordinal``'s records: that chunk's messages are lost, the
    others readable."""
    chunks = chunks_of(shape.data)
    chunk, _ = chunks[ordinal]
    where = shape.data.index(chunk.data) + len(chunk.data) // 2
    readable = [m for i, (_, inside) in enumerate(chunks) if i != ordinal for m in inside]
    return Damaged(f"{shape.name}-flipped-chunk-{ordinal}", shape, flip(shape.data, where), readable,
                   damage=f"chunk {ordinal}")  # fmt: skip


def flipped_summary(shape: Shape) -> Damaged:
    """One byte inverted in the summary's copy of a channel's topic: every message readable, the summary's CRC
    fails."""
    footer = footer_of(shape.data)
    where = shape.data.rindex(b"/chatter") + 3
    assert where > footer.summary_start, "the summary repeats the channel"
    return Damaged(f"{shape.name}-flipped-summary", shape, flip(shape.data, where), list(shape.messages),
                   damage="summary section's CRC")  # fmt: skip


def bad_magic(shape: Shape) -> Damaged:
    """The first byte changed: not an MCAP file at all."""
    return Damaged(f"{shape.name}-bad-magic", shape, b"\x88" + shape.data[1:], [], not_mcap=True)


def damaged(base: Callable[[], list[Shape]] = shapes) -> list[Damaged]:
    """Damaged copies of the chunked (zstd, lz4) and unchunked shapes: cuts, a flipped chunk and summary byte,
    a bad magic."""
    pool = {s.name: s for s in base()}
    out: list[Damaged] = []
    for name in ("chunked-zstd", "chunked-lz4", "unchunked", "chunked-no-summary"):
        out += cuts(pool[name])
    for name in ("chunked-zstd", "chunked-lz4", "chunked-uncompressed", "channels-only-in-chunks"):
        out.append(flipped_chunk(pool[name], 1))
    for name in ("chunked-zstd", "unchunked"):
        out.append(flipped_summary(pool[name]))
    out.append(bad_magic(pool["chunked-zstd"]))
    return out


#: built once per test process (each is a few kB)
SHAPE_LIST: list[Shape] = shapes()
DAMAGED_SHAPES: list[Damaged] = damaged()
