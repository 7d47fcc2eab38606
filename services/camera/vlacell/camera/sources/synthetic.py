"""The ``synthetic`` source: a moving test pattern with the frame number burnt in, paced like a live camera.

Frame ``n`` is the pattern scrolled ``n`` pixel columns to the right (wrapping round), with ``n`` written in
white on a black box in the top-left corner. ``RawFrame.sequence`` is ``n``; it counts every frame this source
object delivered, across re-opens.

Pacing: frames are due every ``1 / fps`` seconds of the context clock's monotonic time, the first one at
:meth:`SyntheticSource.open`; :meth:`SyntheticSource.read` sleeps until the next one is due. A reader that
falls behind gets the next frame at once and the schedule restarts from then (no burst of catch-up frames).
``capture_ns`` is the context clock's ``now_ns()`` when the frame is made.

Threading: driven from one capture thread (not thread-safe), like every source.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any, Literal

import cv2
import numpy as np
from pydantic import Field

from vlacell.camera.sources.base import (
    ChannelOrder,
    FrameSource,
    RawFrame,
    SourceConfig,
    SourceContext,
    SourceError,
    register_source,
)

Image = np.ndarray[Any, np.dtype[np.uint8]]

#: the eight colour bars (RGB), left to right
BAR_COLORS_RGB: tuple[tuple[int, int, int], ...] = (
    (255, 255, 255),  # white
    (255, 255, 0),  # yellow
    (0, 255, 255),  # cyan
    (0, 255, 0),  # green
    (255, 0, 255),  # magenta
    (255, 0, 0),  # red
    (0, 0, 255),  # blue
    (0, 0, 0),  # black
)


def pattern_rgb(pattern: str, width_px: int, height_px: int) -> Image:
    """Frame 0 of ``pattern`` without the number, RGB (H, W, 3).

    ``bars``: eight vertical bars (:data:`BAR_COLORS_RGB`), column ``c`` in bar ``c * 8 // width``.
    ``gradient``: red rises left to right (0..255), green top to bottom (0..255), blue is 128.
    Raises ``ValueError`` for another pattern name.
    """
    if pattern == "bars":
        bar = np.arange(width_px) * len(BAR_COLORS_RGB) // width_px
        row = np.asarray(BAR_COLORS_RGB, dtype=np.uint8)[bar]
        return np.ascontiguousarray(np.broadcast_to(row, (height_px, width_px, 3)))
    if pattern == "gradient":
        image = np.empty((height_px, width_px, 3), dtype=np.uint8)
        image[..., 0] = (np.arange(width_px) * 255 // max(width_px - 1, 1)).astype(np.uint8)[None, :]
        image[..., 1] = (np.arange(height_px) * 255 // max(height_px - 1, 1)).astype(np.uint8)[:, None]
        image[..., 2] = 128
        return image
    raise ValueError(f"unknown synthetic pattern {pattern!r} (bars, gradient)")


class SyntheticSource(FrameSource):
    """A test-pattern camera (see the module docstring). Not thread-safe.

    ``sleep`` (seconds) is how the source waits; tests pass one that advances a ``ManualClock``.
    """

    def __init__(
        self, config: SyntheticConfig, context: SourceContext, *, sleep: Callable[[float], None] = time.sleep
    ) -> None:
        """Render the pattern once; the source delivers nothing until :meth:`open`."""
        self.config = config
        self.context = context
        self._sleep = sleep
        self._period_ns = round(1e9 / config.fps)
        pattern = pattern_rgb(config.pattern, config.width_px, config.height_px)
        if config.order == ChannelOrder.BGR:
            pattern = np.ascontiguousarray(pattern[..., ::-1])
        self._tile = np.concatenate([pattern, pattern], axis=1)  # frame n = a window into it, no roll
        self._open = False
        self._failed = False
        self._sequence = 0
        self._frames_since_open = 0
        self._next_due_ns = 0

    @property
    def nominal_size(self) -> tuple[int, int]:
        """(width, height) from the config."""
        return self.config.width_px, self.config.height_px

    def open(self) -> None:
        """Start (or restart) delivering; the first frame is due at once. Never raises."""
        self._open = True
        self._frames_since_open = 0
        self._next_due_ns = self.context.clock.monotonic_ns()

    def close(self) -> None:
        """Stop delivering (idempotent)."""
        self._open = False

    def read(self, timeout_s: float) -> RawFrame:
        """The next frame, once it is due. Raises :class:`SourceError` when not open, when the next frame is
        not due within ``timeout_s`` (after waiting ``timeout_s``), and once, at the configured
        ``fail_after_frames``; ``ValueError`` for a negative or non-finite timeout."""
        if not math.isfinite(timeout_s) or timeout_s < 0:
            raise ValueError(f"timeout_s is a finite number >= 0, got {timeout_s}")
        if not self._open:
            raise SourceError("synthetic source is not open")
        limit = self.config.fail_after_frames
        if limit is not None and not self._failed and self._frames_since_open >= limit:
            self._failed = True
            self._open = False
            raise SourceError(f"synthetic source: simulated failure after {limit} frames (fail_after_frames)")
        clock = self.context.clock
        wait_ns = self._next_due_ns - clock.monotonic_ns()
        if wait_ns > timeout_s * 1e9:
            self._sleep(timeout_s)
            raise SourceError(
                f"synthetic source: no frame within {timeout_s} s (next one due in {wait_ns} ns)"
            )
        if wait_ns > 0:
            self._sleep(wait_ns / 1e9)
        now_ns = clock.monotonic_ns()
        following = self._next_due_ns + self._period_ns
        self._next_due_ns = following if following > now_ns else now_ns + self._period_ns
        frame = RawFrame(
            pixels=self.render(self._sequence),
            capture_ns=clock.now_ns(),
            order=self.config.order,
            sequence=self._sequence,
        )
        self._sequence += 1
        self._frames_since_open += 1
        return frame

    def render(self, number: int) -> Image:
        """Frame ``number``: the pattern scrolled ``number`` columns right, the number burnt in top-left."""
        width, height = self.config.width_px, self.config.height_px
        offset = number % width
        pixels = self._tile[:, width - offset : 2 * width - offset].copy()
        text = str(number)
        scale = max(0.4, height / 480)
        thickness = max(1, round(2 * scale))
        (text_w, text_h), baseline = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thickness)
        pad = max(2, round(4 * scale))
        pixels[: text_h + baseline + 2 * pad, : text_w + 2 * pad] = 0
        cv2.putText(
            pixels, text, (pad, pad + text_h), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), thickness
        )
        return pixels


@register_source("synthetic", SyntheticSource)
class SyntheticConfig(SourceConfig):
    """Configuration of the ``synthetic`` source: size in pixels, rate in frames per second, pattern, the
    channel order the pixels are delivered in.

    ``fail_after_frames`` is a test / diagnostic knob, not for production: after that many frames since
    opening, one read raises :class:`SourceError` and closes the source (once per source object); after
    re-opening it delivers normally again. Used to exercise a capture worker's recovery.
    """

    type: Literal["synthetic"] = "synthetic"
    width_px: int = Field(default=640, gt=0, le=16384)
    height_px: int = Field(default=480, gt=0, le=16384)
    fps: float = Field(default=30.0, gt=0, le=1000)
    pattern: Literal["bars", "gradient"] = "bars"
    order: ChannelOrder = ChannelOrder.RGB
    fail_after_frames: int | None = Field(default=None, ge=0)
