"""Recovering damaged or unfinished MCAP files: a new, whole file from everything sound in the old one.

:func:`recover` reads the file with :func:`vlacell.mcap.reader.scan` and, unless it is whole and sound (then it
is never touched), writes a new file with the same header profile, schemas, channels, messages (the sound
chunks' and the unchunked ones, in their original order and with their original times), metadata and sound
attachments, then a ``vlacell.recovery`` metadata record saying what was dropped and why. Only a file vlacell's
own recorder was writing that never got an outcome is marked ``vlacell.outcome`` = ``crashed``; a foreign file
is not labelled with vlacell's episode vocabulary.

Where it goes: next to the original as ``<stem>.recovered.mcap`` by default, to ``dst`` if given, or over the
original with ``in_place`` (the recorder does that for its own crashed episodes). Every write goes to a
temporary file first (``fsync``, then ``os.replace``), so a failure never leaves a half-written file, and the
original is never modified unless asked for. Blocking file I/O: call it from a worker thread in a service.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import shutil
import time
from pathlib import Path
from typing import BinaryIO, Final

from mcap.records import Attachment, Channel
from mcap.records import Message as McapMessage
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from vlacell.contracts.messages.episode import Outcome
from vlacell.mcap.reader import (
    _RECORD_HEAD,
    DAMAGE_ERRORS,
    ChunkRef,
    MessageRef,
    RecordingError,
    Scan,
    _parse,
    is_complete,
    is_replayed_channel,
    read_chunk,
    scan,
)
from vlacell.mcap.writer import LIBRARY

__all__ = ["RecoveryReport", "is_complete", "recover", "recovered_name"]

log = logging.getLogger(__name__)

RECOVERY_METADATA: Final = "vlacell.recovery"
OUTCOME_METADATA: Final = "vlacell.outcome"
NOTHING_TO_RECOVER: Final = "nothing to recover: the file is whole and every CRC holds"


@dataclasses.dataclass(frozen=True)
class RecoveryReport:
    """What :func:`recover` did.

    - ``recovered``: False when the file was sound (``reason`` = :data:`NOTHING_TO_RECOVER`; nothing written);
    - ``reason``: where and why the original ended, or what was damaged in it;
    - ``messages``: typed, raw and foreign messages kept (what replay sees); ``records``: messages of every role;
    - ``chunks``: sound chunks kept; ``dropped``: damaged records left out; ``attachments``: attachments kept;
    - ``last_log_time_ns``: log time of the newest message kept (None if none);
    - ``original_size``: bytes of the original; ``dst``: the new file; ``kept``: where the original was kept
      when it was replaced (``keep_original``), else None.
    """

    src: Path
    dst: Path
    recovered: bool
    reason: str
    messages: int = 0
    records: int = 0
    chunks: int = 0
    dropped: int = 0
    attachments: int = 0
    last_log_time_ns: int | None = None
    original_size: int = 0
    kept: Path | None = None


def recovered_name(path: Path) -> Path:
    """Where :func:`recover` writes by default: ``<stem>.recovered.mcap`` next to ``path``."""
    return path.with_name(f"{path.stem}.recovered.mcap")


def corrupt_name(path: Path) -> Path:
    """Where :func:`recover` keeps an original it replaced: ``<name>.corrupt`` next to it."""
    return path.with_name(path.name + ".corrupt")


def recover(
    src: Path,
    dst: Path | None = None,
    *,
    in_place: bool = False,
    keep_original: bool = False,
    overwrite: bool = False,
    chunk_size: int = 1 << 20,
) -> RecoveryReport:
    """Write the sound part of ``src`` as a whole MCAP file (see the module docstring for where).

    ``keep_original`` (in place only) keeps the replaced file as :func:`corrupt_name`. Raises
    :class:`RecordingError` if ``src`` is missing, not MCAP or unreadable, ``ValueError`` for both ``dst`` and
    ``in_place``, ``FileExistsError`` if the new file exists and ``overwrite`` is not set, ``OSError`` if it
    cannot be written (the original is then untouched)."""
    src = Path(src)
    if dst is not None and in_place:
        raise ValueError("give dst or in_place, not both")
    target = src if in_place else (Path(dst) if dst is not None else recovered_name(src))
    result = scan(src)
    if result.sound:
        return RecoveryReport(
            src=src, dst=src, recovered=False, reason=NOTHING_TO_RECOVER, original_size=result.size
        )
    if target != src and target.exists() and not overwrite:
        raise FileExistsError(f"{target} exists (remove it, or pass --force to overwrite it)")
    tmp = target.with_name(f".{target.name}.recovering-{os.getpid()}")
    try:
        report = _rewrite(result, tmp, target, chunk_size)
        kept = None
        if keep_original and target == src:
            kept = corrupt_name(src)
            _keep(src, kept)
        os.replace(tmp, target)
        _sync_dir(target.parent)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    log.info("recovered %s -> %s: %d messages in %d chunks (%s)", src, target, report.messages, report.chunks,
             result.reason)  # fmt: skip
    return dataclasses.replace(report, kept=kept)


def _sync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _keep(src: Path, kept: Path) -> None:
    kept.unlink(missing_ok=True)
    try:
        os.link(src, kept)
    except OSError:
        shutil.copy2(src, kept)


def _rewrite(result: Scan, tmp: Path, target: Path, chunk_size: int) -> RecoveryReport:
    messages = records = attachments = 0
    last: int | None = None
    with open(tmp, "wb") as f:
        writer = McapWriter(f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        library = result.library if result.vlacell else f"{result.library} (recovered by {LIBRARY})".strip()
        writer.start(profile=result.profile, library=library)
        for meta in result.metadata:
            writer.add_metadata(meta.name, dict(meta.metadata))
        schema_ids: dict[int, int] = {}
        channel_ids = {cid: _register(writer, result, ch, schema_ids) for cid, ch in result.channels.items()}
        with open(result.path, "rb") as source:
            items: list[ChunkRef | MessageRef] = [*result.chunks, *result.messages]
            for item in sorted(items, key=lambda ref: ref.offset):
                for record in _messages_of(source, result, item):
                    if record.channel_id not in channel_ids:
                        continue  # declared nowhere readable: listed in result.damage
                    writer.add_message(channel_id=channel_ids[record.channel_id], log_time=record.log_time,
                                       data=record.data, publish_time=record.publish_time,
                                       sequence=record.sequence)  # fmt: skip
                    records += 1
                    if is_replayed_channel(result.channels[record.channel_id]):
                        messages += 1
                        last = record.log_time if last is None else max(last, record.log_time)
            for info in result.attachments:
                if info.crc_ok is False:
                    continue  # a damaged attachment's bytes cannot be trusted: listed as dropped
                source.seek(info.offset + _RECORD_HEAD.size)
                attachment = _parse(Attachment, source.read(info.length))
                writer.add_attachment(attachment.create_time, attachment.log_time, attachment.name,
                                      attachment.media_type, attachment.data)  # fmt: skip
                attachments += 1
        names = {meta.name for meta in result.metadata}
        dropped = [d.what for d in result.damage]
        writer.add_metadata(RECOVERY_METADATA, {
            "reason": result.reason,
            "end": result.stop or "the footer was reached",
            "dropped": "; ".join(dropped)[:4000],
            "messages_kept": str(messages),
            "records_kept": str(records),
            "chunks_kept": str(len(result.chunks)),
            "attachments_kept": str(attachments),
            "last_log_time_ns": "" if last is None else str(last),
            "original_size_bytes": str(result.size),
            "original_name": result.path.name,
            "recovered_ns": str(time.time_ns()),
        })  # fmt: skip
        if result.vlacell and not result.complete and OUTCOME_METADATA not in names:
            writer.add_metadata(OUTCOME_METADATA, {
                "outcome": Outcome.CRASHED.value,
                "notes": f"the recording did not finish ({result.stop}); recovered by vlacell recover",
                "stopped_ns": "" if last is None else str(last),
            })  # fmt: skip
        writer.finish()  # type: ignore[no-untyped-call]
        f.flush()
        os.fsync(f.fileno())
    return RecoveryReport(src=result.path, dst=target, recovered=True, reason=result.reason, messages=messages,
                          records=records, chunks=len(result.chunks), dropped=len(result.damage),
                          attachments=attachments, last_log_time_ns=last, original_size=result.size)  # fmt: skip


def _messages_of(source: BinaryIO, result: Scan, item: ChunkRef | MessageRef) -> list[McapMessage]:
    try:
        if isinstance(item, ChunkRef):
            return [r for r in read_chunk(source, item) if isinstance(r, McapMessage)]
        source.seek(item.offset + _RECORD_HEAD.size)
        return [_parse(McapMessage, source.read(item.length))]
    except DAMAGE_ERRORS as exc:
        raise RecordingError(
            result.path, f"the record at byte {item.offset} changed since the scan: {exc}"
        ) from exc


def _register(writer: McapWriter, result: Scan, channel: Channel, schema_ids: dict[int, int]) -> int:
    schema_id = 0
    if channel.schema_id != 0 and channel.schema_id in result.schemas:
        if channel.schema_id not in schema_ids:
            schema = result.schemas[channel.schema_id]
            schema_ids[channel.schema_id] = writer.register_schema(schema.name, schema.encoding, schema.data)
        schema_id = schema_ids[channel.schema_id]
    return writer.register_channel(channel.topic, channel.message_encoding, schema_id, dict(channel.metadata))
