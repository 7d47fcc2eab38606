"""One episode being recorded: a lossless bounded queue from Zenoh's delivery thread to a writer thread.

:meth:`Recording.offer` runs on Zenoh's thread (the recorder's raw subscription callback): it filters by key and
queues the sample, waiting at most ``block_timeout_s`` when the queue is full (backpressure on the bus) before it
counts the sample as dropped and logs an error. The writer thread owns the :class:`EpisodeWriter`: it writes
every sample with its receive time (wall clock ns) as log time, counts each publisher's sequence gaps
(:mod:`vlacell.mcap.completeness`), flushes whenever the flush interval passed (also while the bus is quiet) and,
on a disk error, stops writing, keeps the reason and discards what follows (the episode is then failed; the
service stays up). :meth:`finish` ends the episode: metadata (the gaps included), summary, footer.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from vlacell.core.bus import RawSample
from vlacell.core.logs import RateLimitedLog
from vlacell.mcap.completeness import COMPLETENESS_METADATA, GapCounter
from vlacell.mcap.writer import EpisodeWriter, WriteError

log = logging.getLogger(__name__)

_STOP = object()


@dataclass(frozen=True)
class RecordingStats:
    """What a recording wrote: messages per key, bytes, drops, raw payloads, the error that stopped it."""

    messages: dict[str, int]
    bytes_written: int
    dropped: int
    raw: int
    error: str | None
    #: messages missing from the publishers' sequences (Zenoh's drops and this queue's), per the gap counter
    missing: int = 0


class Recording:
    """See the module docstring. Construct (creates the file; raises :class:`WriteError`), then :meth:`start`."""

    def __init__(
        self,
        writer_factory: Callable[[], EpisodeWriter],
        key_filter: Callable[[str], bool],
        *,
        depth: int,
        block_timeout_s: float,
        poll_s: float = 0.1,
    ) -> None:
        self.writer = writer_factory()
        self._filter = key_filter
        self._queue: queue.Queue[object] = queue.Queue(maxsize=depth)
        self._block_timeout_s = block_timeout_s
        self._poll_s = poll_s  # wake up this often on a quiet bus to flush
        self._accepting = False
        self._thread = threading.Thread(target=self._run, name="recorder-writer", daemon=True)
        self._warn = RateLimitedLog(log)
        self._on_error: Callable[[str], None] | None = None
        self.dropped = 0
        self._drop_lock = threading.Lock()
        self.error: str | None = None
        self.gaps = GapCounter()  # the writer thread's

    def start(self, on_error: Callable[[str], None] | None = None) -> None:
        """Start the writer thread; ``on_error(reason)`` is called (on that thread) once if writing fails."""
        self._on_error = on_error
        self._accepting = True
        self._thread.start()

    @property
    def queued(self) -> int:
        return self._queue.qsize()

    def offer(self, sample: RawSample) -> None:
        """Zenoh thread: queue ``sample`` if it passes the filter (see the module docstring)."""
        if not self._accepting or not self._filter(sample.key):
            return
        if self.error is not None:  # the writer stopped: nothing will drain the queue
            self._count_drop()
            return
        try:
            self._queue.put(sample, timeout=self._block_timeout_s)
        except queue.Full:
            dropped = self._count_drop()
            self._warn.error("recorder-full", "recording queue full: message dropped", key=sample.key,
                             dropped=dropped)  # fmt: skip

    def _count_drop(self) -> int:
        with self._drop_lock:  # several Zenoh delivery threads may drop at once
            self.dropped += 1
            return self.dropped

    def add_metadata(self, name: str, data: Mapping[str, str], timeout_s: float = 10.0) -> None:
        """Queue a metadata record (written in order with the messages). Raises ``queue.Full`` after
        ``timeout_s`` if the writer does not drain the queue."""
        self._queue.put(("metadata", name, dict(data)), timeout=timeout_s)

    def _run(self) -> None:
        writer = self.writer
        poll_s = self._poll_s
        while True:
            try:
                item = self._queue.get(timeout=poll_s)
            except queue.Empty:
                item = None
            if item is _STOP:
                self._write_completeness()
                return
            if self.error is not None:
                continue  # failed: discard until finish()
            try:
                if isinstance(item, RawSample):
                    message = writer.write(item.key, item.payload, item.encoding, item.received_wall_ns)
                    self.gaps.observe_message(item.key, message)  # the writer decoded it already
                elif isinstance(item, tuple):
                    writer.add_metadata(item[1], item[2])
                else:
                    writer.flush_if_due()
            except (
                Exception
            ) as exc:  # any failure ends this recording (reported, never silent); the service stays
                self.error = f"{type(exc).__name__}: {exc}" if not isinstance(exc, WriteError) else str(exc)
                log.exception("recording failed", extra={"path": str(writer.path), "error": self.error})
                if self._on_error is not None:
                    self._on_error(self.error)

    def _write_completeness(self) -> None:
        """Writer thread, after the last message: what the recording lacks (:mod:`vlacell.mcap.completeness`)."""
        if self.error is not None:
            return
        try:
            self.writer.add_metadata(COMPLETENESS_METADATA, self.gaps.metadata())
        except WriteError as exc:
            self.error = str(exc)
            log.error(
                "completeness record not written", extra={"path": str(self.writer.path), "error": str(exc)}
            )
        if self.gaps.missing:
            log.warning(
                "recording has gaps", extra={"path": str(self.writer.path), "missing": self.gaps.missing}
            )

    def finish(self, outcome_metadata: Mapping[str, str] | None, timeout_s: float = 30.0) -> RecordingStats:
        """Stop accepting, write what is queued, add ``outcome_metadata``, close the file. Blocking: call off the
        event loop. A failed recording is closed unfinished (recoverable) and keeps its error."""
        self._accepting = False
        try:
            if outcome_metadata is not None and self.error is None:
                self.add_metadata("vlacell.outcome", outcome_metadata, timeout_s)
            self._queue.put(_STOP, timeout=timeout_s)
        except queue.Full:
            self.error = self.error or f"writer did not drain its queue within {timeout_s:.0f} s"
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            self.error = self.error or f"writer thread did not finish within {timeout_s:.0f} s"
        try:
            self.writer.close()
        except WriteError as exc:
            self.error = self.error or str(exc)
        return RecordingStats(dict(self.writer.counts), self.writer.bytes_written, self.dropped,
                              self.writer.raw_count, self.error, self.gaps.missing)  # fmt: skip
