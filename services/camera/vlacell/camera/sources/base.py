"""The camera source interface, its configuration base and the source registry.

A source delivers raw frames of one camera device. :meth:`FrameSource.read` blocks (it runs on the camera's own
capture thread, never on the event loop) and returns a :class:`RawFrame` stamped with its capture time. A
source that fails raises :class:`SourceError`; one that ends (a video file without looping) raises
:class:`SourceEnded`; the capture worker then reconnects with backoff.

Registry (:class:`vlacell.core.registry.Registry`): each source type has a config class registered under a name with
:func:`register_source`;
:func:`parse_source_config` builds the config named by ``type`` (importing built-in sources on first use) and
raises :class:`UnknownSourceError` for a name nobody registered.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict

from vlacell.core.bus import Bus
from vlacell.core.clock import SYSTEM_CLOCK, Clock
from vlacell.core.registry import Registry, UnknownNameError


class SourceError(RuntimeError):
    """The device failed (cannot open, read error, disconnected)."""


class SourceEnded(SourceError):
    """The source has no more frames (end of a non-looping video file)."""


class UnknownSourceError(UnknownNameError):
    """No camera source is registered under the requested name."""


class ChannelOrder(StrEnum):
    """Channel order of a source's pixels as delivered (OpenCV devices deliver BGR)."""

    BGR = "bgr"
    RGB = "rgb"


@dataclass(frozen=True)
class RawFrame:
    """One frame as the device delivered it: uint8 (H, W, 3) in ``order``, and its capture time.

    ``capture_ns``: wall time (ns since the epoch) when the frame was captured: the device's own stamp where it
    has one (a twin frame's simulated time), else the time the read returned.
    """

    pixels: np.ndarray[Any, np.dtype[np.uint8]]
    capture_ns: int
    order: ChannelOrder
    sequence: int


class FrameSource(ABC):
    """One camera device. Driven from its capture thread only (not thread-safe)."""

    @abstractmethod
    def open(self) -> None:
        """Open the device. Raises :class:`SourceError`."""

    @abstractmethod
    def read(self, timeout_s: float) -> RawFrame:
        """Block until the next frame (at most ``timeout_s``). Raises :class:`SourceError` (including a
        timeout), :class:`SourceEnded`."""

    @abstractmethod
    def close(self) -> None:
        """Release the device (idempotent)."""

    @property
    @abstractmethod
    def nominal_size(self) -> tuple[int, int] | None:
        """(width, height) the source is configured to deliver, if known before the first frame."""


class SourceConfig(BaseModel):
    """Base of source configurations. Subclasses set ``type`` (a Literal of their registry name)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    type: str


@dataclass(frozen=True)
class SourceContext:
    """Collaborators a source may need: the clock that stamps frames without a device stamp, and the bus
    (the ``zenoh`` source subscribes to a device stream; None where no bus is open, e.g. in unit tests)."""

    clock: Clock = SYSTEM_CLOCK
    bus: Bus | None = None


#: built-in sources, imported on first use (the opencv source needs the `camera` extra)
SOURCES: Registry[SourceConfig, Callable[[Any, SourceContext], FrameSource]] = Registry(
    "camera source",
    {
        "synthetic": "vlacell.camera.sources.synthetic",
        "opencv": "vlacell.camera.sources.opencv",
        "zenoh": "vlacell.camera.sources.zenoh",
    },
    UnknownSourceError,
)


def register_source[C: type[SourceConfig]](
    name: str, factory: Callable[[Any, SourceContext], FrameSource]
) -> Callable[[C], C]:
    """Class decorator for a source config: ``@register_source("opencv", OpenCvSource)``; the factory is called
    as ``factory(config, context)``."""
    return SOURCES.register(name, factory)


def parse_source_config(value: Any) -> SourceConfig:
    """The config of the source named by ``value["type"]``. Raises :class:`UnknownSourceError` or pydantic's
    ``ValidationError``."""
    return SOURCES.parse(value)


def make_source(config: SourceConfig, context: SourceContext | None = None) -> FrameSource:
    """Build the source ``config`` describes. Raises :class:`UnknownSourceError`."""
    return SOURCES.factory(config)(config, context or SourceContext())
