"""Writing one episode to one MCAP file (format: :mod:`vlacell.mcap.convert`).

The file is written in place from the first byte. Until :meth:`EpisodeWriter.close` writes the summary and
footer, it is an *unfinished* file (no footer): :func:`vlacell.mcap.recover.is_complete` says so,
:class:`vlacell.mcap.reader.EpisodeFile` still reads every complete chunk of it, and
:func:`vlacell.mcap.recover.recover` turns it into a complete one. The open chunk lives in memory; it is
written out whenever it reaches ``chunk_size``, on :meth:`~EpisodeWriter.flush`, and by :meth:`write` /
:meth:`~EpisodeWriter.flush_if_due` once ``flush_interval_ms`` has passed since the last flush, so a
SIGKILL loses at most the messages of the last flush interval (plus what the caller had not handed over).
With ``fsync=True`` each flush is also forced to the disk (survives a power cut, costs a few ms).
"""

from __future__ import annotations

import errno
import logging
import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from types import TracebackType
from typing import BinaryIO, Final, Self

from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from vlacell.contracts.messages import Message
from vlacell.mcap.convert import Converter, Record
from vlacell.mcap.schemas import META_ERROR, ROLE_PRIMARY, ROLE_RAW, ChannelSchema

log = logging.getLogger(__name__)

LIBRARY: Final = "vlacell-recorder"
_COMPRESSION: Final = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


class WriteError(OSError):
    """Writing the episode file failed (disk full, I/O error, path not writable). ``errno`` and ``filename``
    are those of the underlying error. After one, the writer accepts nothing more; :meth:`close` only closes
    the file, which stays unfinished (recoverable)."""


class EpisodeWriter:
    """Writes one episode file.

    Threading: one thread (the recorder's writer thread) calls every method. ``clock`` returns monotonic ns
    (injectable for tests) and only paces the flushes.

    Raises :class:`WriteError` from the constructor if the file cannot be created (it must not exist unless
    ``overwrite``), and from every method on a disk error; ``ValueError`` for bad settings or arguments.
    """

    def __init__(
        self,
        path: Path,
        *,
        chunk_size: int = 1 << 20,
        compression: str = "zstd",
        flush_interval_ms: int = 500,
        fsync: bool = False,
        overwrite: bool = False,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of {sorted(_COMPRESSION)}, got {compression!r}")
        if chunk_size <= 0 or flush_interval_ms <= 0:
            raise ValueError("chunk_size and flush_interval_ms must be positive")
        self.path = Path(path)
        self._flush_interval_ns = flush_interval_ms * 1_000_000
        self._fsync = fsync
        self._clock = clock
        self._converter = Converter()
        self._schemas: dict[tuple[str, str], int] = {}
        self._channels: dict[tuple[str, str, str, str], int] = {}
        self._dirty = False
        self._failed: WriteError | None = None
        self._closed = False
        self._size = 0
        #: messages per primary or raw topic (what replay sees), counted as written
        self.counts: dict[str, int] = {}
        #: messages recorded raw (not a vlacell payload, or it failed to decode)
        self.raw_count = 0
        #: MCAP messages of every role (images and views included)
        self.record_count = 0
        #: log time of the newest message written, ns (None before the first)
        self.last_log_time_ns: int | None = None
        try:
            self._file: BinaryIO = open(self.path, "wb" if overwrite else "xb")  # noqa: SIM115 (held open)
        except OSError as exc:
            raise self._error("cannot create", exc) from exc
        try:
            self._mcap = McapWriter(self._file, chunk_size=chunk_size, compression=_COMPRESSION[compression])
            self._mcap.start(profile="", library=LIBRARY)
            self._file.flush()
        except OSError as exc:
            error = self._error("cannot write the header of", exc)
            self._failed = error
            self._closed = True
            self._close_file()
            raise error from exc
        self._last_flush_ns = clock()

    @property
    def bytes_written(self) -> int:
        """Bytes handed to the file so far (the open chunk excluded); the file size once closed.

        Safe to read from another thread (the HTTP API): while the file is being closed it answers the last
        size known."""
        if self._file.closed:
            return self._size
        try:
            return self._file.tell()
        except (OSError, ValueError):  # closed under our feet by the writer thread
            return self._size

    @property
    def closed(self) -> bool:
        """True once :meth:`close` ran."""
        return self._closed

    def write(self, key: str, payload: bytes, encoding: str, log_time_ns: int) -> Message | None:
        """Record one bus message received on ``key`` at ``log_time_ns`` (ns, the recorder's receive time); return
        it decoded, or None when it was recorded raw.

        A payload that is not a decodable vlacell message is recorded raw (counted in :attr:`raw_count`).
        Flushes the open chunk when the flush interval has passed. Raises :class:`WriteError` on a disk error
        (or after an earlier one), ``ValueError`` after :meth:`close` or for a negative time.
        """
        self._check_open()
        if log_time_ns < 0:
            raise ValueError(f"log_time_ns must be >= 0, got {log_time_ns}")
        message, records = self._converter.decode_and_convert(key, payload, encoding, log_time_ns)
        try:
            for record in records:
                self._add(record)
        except OSError as exc:
            raise self._fail("cannot write to", exc) from exc
        self.last_log_time_ns = log_time_ns
        self.flush_if_due()
        return message

    def _add(self, record: Record) -> None:
        channel = self._channel(record)
        self._mcap.add_message(
            channel_id=channel,
            log_time=record.log_time_ns,
            data=record.payload,
            publish_time=record.publish_time_ns,
            sequence=record.sequence,
        )
        self._dirty = True
        self.record_count += 1
        if record.role in (ROLE_PRIMARY, ROLE_RAW):
            self.counts[record.topic] = self.counts.get(record.topic, 0) + 1
            if record.role == ROLE_RAW:
                self.raw_count += 1

    def _channel(self, record: Record) -> int:
        schema_name = record.schema.name if record.schema is not None else ""
        key = (record.topic, record.role, record.message_encoding, schema_name)
        channel = self._channels.get(key)
        if channel is None:
            schema_id = self._schema(record.schema) if record.schema is not None else 0
            channel = self._mcap.register_channel(
                topic=record.topic,
                message_encoding=record.message_encoding,
                schema_id=schema_id,
                metadata=dict(record.metadata),
            )
            self._channels[key] = channel
            if record.role == ROLE_RAW:
                log.warning("recording %s raw (%s)", record.topic, record.metadata.get(META_ERROR, ""))
        return channel

    def _schema(self, schema: ChannelSchema) -> int:
        key = (schema.name, schema.encoding)
        schema_id = self._schemas.get(key)
        if schema_id is None:
            schema_id = self._mcap.register_schema(
                name=schema.name, encoding=schema.encoding, data=schema.data
            )
            self._schemas[key] = schema_id
        return schema_id

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write a metadata record (e.g. ``vlacell.episode``) and flush, so it is on disk at once.

        Raises ``ValueError`` unless every key and value is a string, :class:`WriteError` on a disk error.
        """
        self._check_open()
        if not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
            raise ValueError(f"metadata {name!r} must map str to str")
        self.flush()  # the open chunk first, so records lie in the file in the order they happened
        try:
            self._mcap.add_metadata(name, dict(data))
        except OSError as exc:
            raise self._fail("cannot write metadata to", exc) from exc
        self.flush()

    def flush(self) -> None:
        """Write the open chunk (if any) and everything buffered to the file; ``os.fsync`` if ``fsync``.

        Raises :class:`WriteError` on a disk error.
        """
        self._check_open()
        try:
            self._mcap.flush()  # type: ignore[no-untyped-call]
            if self._fsync:
                os.fsync(self._file.fileno())
        except OSError as exc:
            raise self._fail("cannot flush", exc) from exc
        self._dirty = False
        self._last_flush_ns = self._clock()

    def flush_if_due(self) -> bool:
        """Flush if unflushed messages are older than the flush interval; True if it flushed.

        :meth:`write` calls it; a writer thread that waits for messages should call it when it wakes up
        without one, so the last messages before a quiet spell also reach the disk in time.
        """
        if self._dirty and self._clock() - self._last_flush_ns >= self._flush_interval_ns:
            self.flush()
            return True
        return False

    def close(self) -> None:
        """Finish the file (last chunk, summary, footer) and close it. Idempotent.

        After a :class:`WriteError` it only closes the file (left unfinished). Raises :class:`WriteError` if
        finishing fails (the file is closed anyway and stays unfinished).
        """
        if self._closed:
            return
        self._closed = True
        try:
            if self._failed is None:
                self._mcap.finish()  # type: ignore[no-untyped-call]
                self._file.flush()
                if self._fsync:
                    os.fsync(self._file.fileno())
        except OSError as exc:
            raise self._fail("cannot finish", exc) from exc
        finally:
            self._close_file()

    def _close_file(self) -> None:
        try:
            self._size = self._file.tell()
            self._file.close()
        except OSError as exc:
            # closing flushes the buffer: a failure here means the tail did not reach the disk
            if self._failed is None:
                raise self._fail("cannot close", exc) from exc
            log.warning("closing %s after an earlier write error failed too: %s", self.path, exc)

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"episode writer for {self.path} is closed")
        if self._failed is not None:
            raise WriteError(
                self._failed.errno, f"{self.path}: writer stopped after an earlier error", str(self.path)
            )

    def _error(self, what: str, exc: OSError) -> WriteError:
        code = exc.errno if exc.errno is not None else errno.EIO
        return WriteError(code, f"{what} {self.path}: {exc.strerror or exc}", str(self.path))

    def _fail(self, what: str, exc: OSError) -> WriteError:
        error = self._error(what, exc)
        if self._failed is None:
            self._failed = error
            log.error("episode file %s failed: %s (it stays unfinished; recover it later)", self.path, error)
        return error
