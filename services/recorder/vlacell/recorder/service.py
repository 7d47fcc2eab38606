"""The recorder service: episodes over HTTP, every cell topic into one MCAP file per episode.

One raw subscription of the whole cell (``vlacell/<cell>/**``) is declared at start and stays, so an episode's
first messages are not lost to subscription propagation; its callback (Zenoh's thread) hands samples to the
running :class:`~vlacell.recorder.recording.Recording`, if any. Starting an episode creates the file, writes
the ``vlacell.episode`` metadata, then publishes ``EpisodeEvent(started)`` (task, scenario) which the policy and
robot follow; stopping publishes ``EpisodeEvent(stopped)``, records ``tail_ms`` more, then writes the outcome
metadata and closes the file. One episode at a time per cell. A disk error ends the episode as ``failed`` with
the reason (and stops the cell's episode); the service stays up. On start, crashed recordings are recovered.
"""

from __future__ import annotations

import asyncio
import json
import logging
import platform
import shutil
import time
from importlib.metadata import PackageNotFoundError, version
from typing import Any

from vlacell.contracts.messages import EpisodeEvent, EpisodeEventKind, Outcome
from vlacell.contracts.scenario import ScenarioRequest
from vlacell.contracts.topics import EPISODE_EVENTS, KeyFilter, cell_pattern
from vlacell.core import __version__
from vlacell.core.bus import Publisher, RawSample
from vlacell.core.metrics import Metric
from vlacell.core.runtime import Check, Service, ServiceRuntime
from vlacell.mcap.writer import EpisodeWriter, WriteError
from vlacell.recorder.episodes import EpisodeInfo, EpisodeStore, Status, new_episode_id
from vlacell.recorder.recording import Recording
from vlacell.recorder.settings import RecorderSettings

log = logging.getLogger(__name__)


class EpisodeConflict(Exception):
    """An episode is already running (``running_id``) or the named one is not running."""

    def __init__(self, message: str, running_id: str | None) -> None:
        super().__init__(message)
        self.running_id = running_id


class EpisodeNotFound(KeyError):
    """No episode has this id."""


class StorageError(Exception):
    """The episode could not be recorded (disk full, unwritable directory); it is kept as ``failed``."""

    def __init__(self, message: str, info: EpisodeInfo) -> None:
        super().__init__(message)
        self.info = info


def _versions() -> dict[str, str]:
    out = {"vlacell": __version__, "python": platform.python_version()}
    for package in ("eclipse-zenoh", "mcap", "pydantic"):
        try:
            out[package] = version(package)
        except PackageNotFoundError:
            out[package] = "unknown"
    return out


class RecorderService(Service):
    """See the module docstring."""

    name = "recorder"
    protected_reads = (r"/episodes/[^/]+/mcap",)  # recordings hold camera images: the token downloads them

    def __init__(self, settings: RecorderSettings) -> None:
        self.settings = settings
        self.store = EpisodeStore(settings.recordings_dir)
        self.filter = KeyFilter(
            settings.key_patterns(settings.include) or [cell_pattern(settings.cell)],
            settings.key_patterns(settings.exclude),
        )
        self.current: EpisodeInfo | None = None
        self.recording: Recording | None = None
        self.recovered: list[str] = []
        self._lock = asyncio.Lock()
        self._events: Publisher[EpisodeEvent] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._block_timeout_s = 1.0
        self.episodes_recorded = 0
        self.storage_error: str | None = None

    async def start(self, runtime: ServiceRuntime) -> None:
        self._loop = asyncio.get_running_loop()
        self._block_timeout_s = runtime.bus.settings.lossless_block_timeout_ms / 1000
        try:
            self.recovered = await asyncio.to_thread(self.store.load)
        except OSError as exc:  # unwritable / missing directory: stay up, unready, every start answers 507
            self.storage_error = f"recordings directory unusable: {exc}"
            log.error(
                "recordings directory unusable", extra={"path": str(self.store.directory), "error": str(exc)}
            )
        self._events = runtime.bus.publisher(EPISODE_EVENTS)
        runtime.bus.subscribe_raw(cell_pattern(self.settings.cell), callback=self._on_sample)

    async def stop(self) -> None:
        if self.current is not None and self.recording is not None:
            await self.stop_episode(self.current.id, Outcome.ABORTED, "recorder shut down during the episode")

    def _on_sample(self, sample: RawSample) -> None:
        recording = self.recording
        if recording is not None:
            recording.offer(sample)

    # -- episodes --------------------------------------------------------------------------------------

    async def start_episode(
        self, task: str, scenario: ScenarioRequest | None = None, tags: list[str] | None = None
    ) -> EpisodeInfo:
        """Start recording and publish the start event. Raises :class:`EpisodeConflict` when one is running,
        :class:`StorageError` when the file cannot be created (the episode is kept as failed)."""
        async with self._lock:
            if self.current is not None:
                raise EpisodeConflict(f"episode {self.current.id} is running", self.current.id)
            now = time.time_ns()
            episode_id = new_episode_id(now)
            path = self.store.mcap_path(episode_id)
            info = EpisodeInfo(id=episode_id, task=task, cell=self.settings.cell, scenario=scenario,
                               tags=tags or [], started_ns=now, file=path.name)  # fmt: skip
            try:
                recording = await asyncio.to_thread(self._open, path)
            except (WriteError, OSError) as exc:
                failed = info.model_copy(
                    update={"status": Status.FAILED, "error": str(exc), "stopped_ns": now}
                )
                await asyncio.to_thread(self._save_quietly, failed)
                log.error("episode could not start", extra={"episode": episode_id, "error": str(exc)})
                raise StorageError(str(exc), failed) from exc
            recording.add_metadata("vlacell.episode", self._episode_metadata(info))
            self.recording, self.current = recording, info
            recording.start(on_error=self._on_write_error)
            await asyncio.to_thread(self.store.save, info)
            assert self._events is not None
            self._events.put(EpisodeEvent(header=self._events.header(), episode_id=episode_id,
                                          kind=EpisodeEventKind.STARTED, task=task,
                                          scenario=scenario))  # fmt: skip
            log.info("episode started", extra={"episode": episode_id, "task": task})
            return info

    def _open(self, path: Any) -> Recording:
        """Blocking: check free space and the directory, create the file."""
        self.store.check_writable()
        self.storage_error = None
        free_mb = shutil.disk_usage(self.store.directory).free / 1e6
        if free_mb < self.settings.min_free_mb:
            raise OSError(28, f"only {free_mb:.0f} MB free in {self.store.directory} "
                              f"(min_free_mb {self.settings.min_free_mb})")  # fmt: skip
        s = self.settings
        return Recording(
            lambda: EpisodeWriter(
                path,
                chunk_size=s.chunk_size_bytes,
                compression=s.compression,
                flush_interval_ms=s.flush_interval_ms,
                fsync=s.fsync,
            ),
            self.filter,
            depth=s.queue_depth,
            block_timeout_s=self._block_timeout_s,
            poll_s=s.flush_interval_ms / 4000,
        )

    def _episode_metadata(self, info: EpisodeInfo) -> dict[str, str]:
        return {
            "id": info.id,
            "task": info.task,
            "cell": info.cell,
            "scenario": info.scenario.model_dump_json() if info.scenario is not None else "null",
            "tags": json.dumps(info.tags),
            "started_ns": str(info.started_ns),
            "versions": json.dumps(_versions()),
            "settings": self.settings.model_dump_json(),
        }

    def _save_quietly(self, info: EpisodeInfo) -> None:
        try:
            self.store.save(info)
        except OSError as exc:
            self.store.episodes[info.id] = info  # still listed while the service runs
            log.error("episode index not writable", extra={"episode": info.id, "error": str(exc)})

    def _on_write_error(self, reason: str) -> None:
        """Writer thread: the disk failed; end the episode from the event loop."""
        if self._loop is not None and self.current is not None:
            episode_id = self.current.id
            asyncio.run_coroutine_threadsafe(
                self.stop_episode(episode_id, Outcome.ABORTED, f"recording failed: {reason}", failed=True),
                self._loop,
            )

    async def stop_episode(self, episode_id: str, outcome: Outcome, notes: str = "", *,
                           failed: bool = False) -> EpisodeInfo:  # fmt: skip
        """Publish the stop event, record the tail, finish the file. Raises :class:`EpisodeNotFound` for an
        unknown id, :class:`EpisodeConflict` when that episode is not the running one."""
        async with self._lock:
            current, recording = self.current, self.recording
            if current is None or current.id != episode_id or recording is None:
                if episode_id not in self.store.episodes:
                    raise EpisodeNotFound(episode_id)
                raise EpisodeConflict(f"episode {episode_id} is not running",
                                      current.id if current else None)  # fmt: skip
            assert self._events is not None
            self._events.put(EpisodeEvent(header=self._events.header(), episode_id=episode_id,
                                          kind=EpisodeEventKind.STOPPED, outcome=outcome))  # fmt: skip
            await asyncio.sleep(self.settings.tail_ms / 1000)
            stopped = time.time_ns()
            outcome_meta = {"outcome": str(outcome), "notes": notes, "stopped_ns": str(stopped)}
            stats = await asyncio.to_thread(recording.finish, outcome_meta)
            error = stats.error
            status = Status.FAILED if failed or error else Status.FINISHED
            path = self.store.mcap_path(episode_id)
            size = path.stat().st_size if path.exists() else 0
            info = current.model_copy(update={
                "status": status, "outcome": outcome, "notes": notes, "stopped_ns": stopped,
                "messages": stats.messages, "file_size_bytes": size, "dropped": stats.dropped,
                "missing": stats.missing, "raw": stats.raw, "error": error})  # fmt: skip
            self.current, self.recording = None, None
            self.episodes_recorded += 1
            await asyncio.to_thread(self._save_quietly, info)
            total = sum(stats.messages.values())
            log.info("episode stopped", extra={"episode": episode_id, "outcome": str(outcome),
                                               "status": str(status), "messages": total})  # fmt: skip
            return info

    def get(self, episode_id: str) -> EpisodeInfo:
        """The episode's info, live counts for the running one. Raises :class:`EpisodeNotFound`."""
        info = self.store.episodes.get(episode_id)
        if info is None:
            raise EpisodeNotFound(episode_id)
        recording = self.recording
        if self.current is not None and self.current.id == episode_id and recording is not None:
            writer = recording.writer
            return info.model_copy(update={"messages": dict(writer.counts), "file_size_bytes": writer.bytes_written,
                                           "dropped": recording.dropped, "raw": writer.raw_count})  # fmt: skip
        return info

    # -- health ----------------------------------------------------------------------------------------

    def checks(self, now_monotonic_ns: int) -> list[Check]:
        directory = self.store.directory
        ok = directory.is_dir() and self.storage_error is None
        detail = str(directory) if ok else (self.storage_error or f"{directory} is not a directory")
        checks = [Check("recordings dir", ok, detail)]
        recording = self.recording
        if recording is not None:
            checks.append(Check("writer", recording.error is None, recording.error or "writing"))
            depth = self.settings.queue_depth
            checks.append(Check("queue", recording.queued < depth, f"{recording.queued}/{depth} queued"))
        return checks

    def metrics(self) -> list[Metric]:
        episodes = Metric("vlacell_recorder_episodes_total", "counter", "episodes finished since start")
        messages = Metric("vlacell_recorder_messages", "gauge", "messages written in the running episode")
        dropped = Metric("vlacell_recorder_dropped", "gauge", "messages dropped in the running episode")
        queued = Metric("vlacell_recorder_queued", "gauge", "messages waiting for the writer thread")
        written = Metric("vlacell_recorder_bytes", "gauge", "bytes written in the running episode")
        episodes.add(self.episodes_recorded)
        recording = self.recording
        if recording is not None:
            messages.add(sum(recording.writer.counts.values()))
            dropped.add(recording.dropped)
            queued.add(recording.queued)
            written.add(recording.writer.bytes_written)
        return [episodes, messages, dropped, queued, written]
