"""Settings of the recorder service (environment prefix ``VLACELL_RECORDER_``; ``vlacell recorder --help``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, field_validator
from pydantic_settings import NoDecode, SettingsConfigDict

from vlacell.contracts.ports import HTTP_PORTS
from vlacell.contracts.topics import TOPICS, cell_key
from vlacell.core.settings import ServiceSettings


def _split(value: object) -> object:
    if isinstance(value, str):
        return tuple(part.strip() for part in value.split(",") if part.strip())
    return value


class RecorderSettings(ServiceSettings):
    """Everything the recorder service reads at start.

    ``include`` / ``exclude``: topic names of the topic table (``camera.frames``, ``camera.device``; see
    ``vlacell topics``) or Zenoh key expressions relative to the cell (``camera/**``). Empty ``include`` = every
    key of the cell; ``exclude`` wins.
    """

    model_config = SettingsConfigDict(env_prefix="VLACELL_RECORDER_")

    http_port: int = HTTP_PORTS["recorder"]
    recordings_dir: Path = Field(
        default=Path("recordings"), description="one MCAP + one JSON index per episode"
    )
    include: Annotated[tuple[str, ...], NoDecode] = ()
    exclude: Annotated[tuple[str, ...], NoDecode] = ()
    compression: Literal["zstd", "lz4", "none"] = "zstd"
    chunk_size_bytes: int = Field(default=1 << 20, ge=4096, le=1 << 30)
    flush_interval_ms: int = Field(
        default=500, gt=0, le=1000, description="the open chunk is written at least this often (data at risk)"
    )
    fsync: bool = Field(default=False, description="force every flush to the disk (survives a power cut)")
    queue_depth: int = Field(
        default=20_000, ge=16, le=1_000_000, description="messages buffered between the bus and the writer"
    )
    tail_ms: int = Field(
        default=300, ge=0, le=10_000, description="keep recording this long after the stop event (in flight)"
    )
    min_free_mb: int = Field(default=100, ge=0, description="refuse to start an episode with less disk free")

    @field_validator("include", "exclude", mode="before")
    @classmethod
    def _split_lists(cls, value: object) -> object:
        return _split(value)

    @field_validator("include", "exclude")
    @classmethod
    def _check_filters(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        for item in value:
            if "/" not in item and "*" not in item and item not in TOPICS:
                raise ValueError(
                    f"{item!r} is neither a topic name ({', '.join(sorted(TOPICS))}) nor a key expression"
                )
        return value

    def key_patterns(self, names: tuple[str, ...]) -> list[str]:
        """The cell-prefixed key expressions of ``include`` or ``exclude`` entries."""
        patterns = []
        for item in names:
            if item in TOPICS:
                patterns.append(TOPICS[item].pattern(self.cell))
            else:
                patterns.append(cell_key(self.cell, item))
        return patterns
