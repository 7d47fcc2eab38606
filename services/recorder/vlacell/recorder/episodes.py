"""The episode index: one JSON file beside each episode's MCAP file, and recovery of crashed recordings.

``<dir>/<id>.mcap`` holds the recording, ``<dir>/<id>.json`` the :class:`EpisodeInfo` (written atomically at
start, at stop and after recovery). An episode whose index still says ``recording`` when the recorder starts was
cut short by a crash: :meth:`EpisodeStore.load` recovers its file into a complete MCAP (every complete chunk
kept, see :mod:`vlacell.mcap.recover`) and marks it ``crashed``. Threading: one owner (the service);
methods do blocking file I/O, call them off the event loop.
"""

from __future__ import annotations

import logging
import os
import secrets
import time
from enum import StrEnum
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from vlacell.contracts.messages import Outcome
from vlacell.contracts.scenario import ScenarioRequest
from vlacell.mcap.reader import RecordingError, open_episode
from vlacell.mcap.recover import recover

log = logging.getLogger(__name__)


class Status(StrEnum):
    """Where an episode's recording stands."""

    RECORDING = "recording"
    FINISHED = "finished"
    CRASHED = "crashed"  # the recorder died mid-episode; the file was recovered
    FAILED = "failed"  # the recording could not be written (disk full, unwritable directory)


class EpisodeInfo(BaseModel):
    """Everything ``GET /episodes/{id}`` answers. Times are ns since the epoch, sizes bytes."""

    model_config = ConfigDict(extra="forbid")

    id: str
    task: str
    cell: str
    scenario: ScenarioRequest | None = None
    tags: list[str] = Field(default_factory=list)
    status: Status = Status.RECORDING
    outcome: Outcome | None = None
    notes: str = ""
    started_ns: int
    stopped_ns: int | None = None
    file: str
    file_size_bytes: int = 0
    messages: dict[str, int] = Field(default_factory=dict)
    dropped: int = 0
    #: messages missing from the publishers' sequence numbers (what the recording lacks, Zenoh's drops included)
    missing: int = 0
    raw: int = 0
    error: str | None = None

    @property
    def duration_s(self) -> float | None:
        return None if self.stopped_ns is None else (self.stopped_ns - self.started_ns) / 1e9

    def public(self) -> dict[str, Any]:
        """The JSON body for the API (with the duration)."""
        return {**self.model_dump(mode="json"), "duration_s": self.duration_s}


def new_episode_id(now_ns: int | None = None) -> str:
    """``ep-YYYYmmdd-HHMMSS-xxxx`` (UTC, 4 random hex digits): sortable by start, unique in practice."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime((now_ns or time.time_ns()) / 1e9))
    return f"ep-{stamp}-{secrets.token_hex(2)}"


class EpisodeStore:
    """The episodes of one recordings directory."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self.episodes: dict[str, EpisodeInfo] = {}

    def mcap_path(self, episode_id: str) -> Path:
        return self.directory / f"{episode_id}.mcap"

    def _index_path(self, episode_id: str) -> Path:
        return self.directory / f"{episode_id}.json"

    def check_writable(self) -> None:
        """Create the directory if needed and prove it writable. Raises ``OSError`` with the reason."""
        self.directory.mkdir(parents=True, exist_ok=True)
        probe = self.directory / f".write-probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()

    def save(self, info: EpisodeInfo) -> None:
        """Write the index file atomically (temp file + rename). Raises ``OSError``."""
        self.episodes[info.id] = info
        path = self._index_path(info.id)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(info.model_dump_json(indent=2))
        os.replace(tmp, path)

    def load(self) -> list[str]:
        """Read every index file; recover episodes a crash left ``recording``. Returns the recovered ids.

        An unreadable index file is logged and skipped (the MCAP stays where it is)."""
        self.check_writable()
        recovered = []
        for path in sorted(self.directory.glob("*.json")):
            try:
                info = EpisodeInfo.model_validate_json(path.read_text())
            except (OSError, ValueError) as exc:
                log.error(
                    "unreadable episode index skipped", extra={"path": str(path), "error": str(exc)[:300]}
                )
                continue
            self.episodes[info.id] = info
            if info.status is Status.RECORDING:
                self.recover_crashed(info)
                recovered.append(info.id)
        return recovered

    def recover_crashed(self, info: EpisodeInfo) -> EpisodeInfo:
        """Recover the file of an episode the recorder did not finish; mark it crashed (or failed if unreadable)."""
        path = self.mcap_path(info.id)
        update: dict[str, Any] = {"status": Status.CRASHED, "outcome": Outcome.CRASHED}
        try:
            report = recover(path, in_place=True)
            episode = open_episode(path)
            update |= {
                "messages": episode.topics(),
                "file_size_bytes": path.stat().st_size,
                "stopped_ns": report.last_log_time_ns or info.started_ns,
                "notes": (info.notes + "\n" if info.notes else "")
                + f"recorder stopped mid-episode; recovered {report.messages} messages ({report.reason})",
            }
            log.warning("crashed episode recovered", extra={"episode": info.id, "messages": report.messages})
        except (RecordingError, OSError) as exc:
            update |= {
                "status": Status.FAILED,
                "error": f"recovery failed: {exc}",
                "stopped_ns": info.started_ns,
            }
            log.error("crashed episode could not be recovered", extra={"episode": info.id, "error": str(exc)})
        fixed = info.model_copy(update=update)
        self.save(fixed)
        return fixed

    def listing(self) -> list[EpisodeInfo]:
        """Every episode, newest first."""
        return sorted(self.episodes.values(), key=lambda e: e.started_ns, reverse=True)
