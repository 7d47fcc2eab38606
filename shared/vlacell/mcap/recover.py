"""Recovering crashed episode files: an unfinished or cut MCAP file becomes a complete one.

:func:`recover` reads the file with :func:`vlacell.mcap.reader.scan` (every complete chunk; the cut tail
is dropped), and writes a new file with the same schemas, channels, metadata and messages, in the original
order and with the original times, then a ``vlacell.recovery`` metadata record (and ``vlacell.outcome`` =
``crashed`` when the episode never got one). The new file replaces the old one atomically (temporary file in
the same directory, ``fsync``, ``os.replace``). Blocking file I/O: call it from a worker thread in a service.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import shutil
import time
from pathlib import Path
from typing import Final

from mcap.records import Channel
from mcap.records import Message as McapMessage
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from vlacell.contracts.messages.episode import Outcome
from vlacell.mcap.reader import (
    DAMAGE_ERRORS,
    RecordingError,
    Scan,
    is_complete,
    is_replayed_channel,
    read_chunk,
    scan,
)
from vlacell.mcap.writer import LIBRARY

__all__ = ["RecoveryReport", "is_complete", "recover"]

log = logging.getLogger(__name__)

RECOVERY_METADATA: Final = "vlacell.recovery"
OUTCOME_METADATA: Final = "vlacell.outcome"
NOTHING_TO_RECOVER: Final = "nothing to recover: the file is complete"


@dataclasses.dataclass(frozen=True)
class RecoveryReport:
    """What :func:`recover` did.

    - ``recovered``: False when the file was already complete (``reason`` = :data:`NOTHING_TO_RECOVER`);
    - ``reason``: where and why the original ended;
    - ``messages``: typed and raw messages kept (what replay sees); ``records``: MCAP messages of every role;
    - ``chunks``: complete chunks kept; ``last_log_time_ns``: log time of the newest typed or raw message kept (None if
      none);
    - ``original_size``: bytes of the original; ``dst``: the complete file; ``kept``: where the original was
      kept (``keep_original``), else None.
    """

    src: Path
    dst: Path
    recovered: bool
    reason: str
    messages: int = 0
    records: int = 0
    chunks: int = 0
    last_log_time_ns: int | None = None
    original_size: int = 0
    kept: Path | None = None


def corrupt_name(path: Path) -> Path:
    """Where :func:`recover` keeps an original it replaced: ``<name>.corrupt`` next to it."""
    return path.with_name(path.name + ".corrupt")


def recover(
    src: Path, dst: Path | None = None, *, keep_original: bool = False, chunk_size: int = 1 << 20
) -> RecoveryReport:
    """Rewrite the unfinished or cut episode file ``src`` as a complete MCAP file at ``dst`` (default: ``src``).

    A complete ``src`` is left alone (``recovered`` False). With ``keep_original`` and ``dst`` = ``src``, the
    original stays as :func:`corrupt_name`. Raises :class:`RecordingError` if ``src`` is missing, not MCAP or
    unreadable, ``OSError`` if the new file cannot be written (the original is then untouched).
    """
    src = Path(src)
    target = Path(dst) if dst is not None else src
    if is_complete(src):
        return RecoveryReport(src=src, dst=src, recovered=False, reason=NOTHING_TO_RECOVER)
    result = scan(src)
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
    log.info(
        "recovered %s -> %s: %d messages in %d chunks (%s)",
        src,
        target,
        report.messages,
        report.chunks,
        result.reason,
    )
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
    messages = records = 0
    last: int | None = None
    with open(tmp, "wb") as f:
        writer = McapWriter(f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        writer.start(profile="", library=f"{LIBRARY} recover")
        for meta in result.metadata:
            writer.add_metadata(meta.name, dict(meta.metadata))
        schema_ids: dict[int, int] = {}
        channel_ids = {cid: _register(writer, result, ch, schema_ids) for cid, ch in result.channels.items()}
        with open(result.path, "rb") as source:
            for ref in result.chunks:
                try:
                    chunk_records = read_chunk(source, ref)
                except DAMAGE_ERRORS as exc:
                    raise RecordingError(result.path, f"chunk at byte {ref.offset} changed: {exc}") from exc
                for record in chunk_records:
                    if not isinstance(record, McapMessage):
                        continue
                    channel = result.channels[record.channel_id]
                    writer.add_message(
                        channel_id=channel_ids[record.channel_id],
                        log_time=record.log_time,
                        data=record.data,
                        publish_time=record.publish_time,
                        sequence=record.sequence,
                    )
                    records += 1
                    if is_replayed_channel(channel):
                        messages += 1
                        last = record.log_time if last is None else max(last, record.log_time)
        names = {meta.name for meta in result.metadata}
        writer.add_metadata(
            RECOVERY_METADATA,
            {
                "reason": result.reason,
                "messages_kept": str(messages),
                "records_kept": str(records),
                "chunks_kept": str(len(result.chunks)),
                "last_log_time_ns": "" if last is None else str(last),
                "original_size_bytes": str(result.size),
                "original_name": result.path.name,
                "recovered_ns": str(time.time_ns()),
            },
        )
        if OUTCOME_METADATA not in names:
            writer.add_metadata(
                OUTCOME_METADATA,
                {
                    "outcome": Outcome.CRASHED.value,
                    "notes": f"the recording did not finish ({result.reason}); recovered by vlacell recover",
                    "stopped_ns": "" if last is None else str(last),
                },
            )
        writer.finish()  # type: ignore[no-untyped-call]
        f.flush()
        os.fsync(f.fileno())
    return RecoveryReport(
        src=result.path,
        dst=target,
        recovered=True,
        reason=result.reason,
        messages=messages,
        records=records,
        chunks=len(result.chunks),
        last_log_time_ns=last,
        original_size=result.size,
    )


def _register(writer: McapWriter, result: Scan, channel: Channel, schema_ids: dict[int, int]) -> int:
    schema_id = 0
    if channel.schema_id != 0:
        if channel.schema_id not in schema_ids:
            schema = result.schemas[channel.schema_id]
            schema_ids[channel.schema_id] = writer.register_schema(schema.name, schema.encoding, schema.data)
        schema_id = schema_ids[channel.schema_id]
    return writer.register_channel(channel.topic, channel.message_encoding, schema_id, dict(channel.metadata))
