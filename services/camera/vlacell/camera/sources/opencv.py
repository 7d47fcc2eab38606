"""The ``opencv`` source: a USB camera (index), a network stream (RTSP / HTTP URL) or a video file, read with
``cv2.VideoCapture``. Needs the ``camera`` extra (opencv-python-headless).

Frames come as OpenCV delivers them, BGR (``order`` in the config says otherwise for a device that does not);
grey and BGRA frames are expanded / reduced to three channels. ``capture_ns`` is the context clock's
``now_ns()`` when the read returns.

Video files behave like a live camera: with ``realtime`` (the default) frames are paced at the file's own rate
(``CAP_PROP_FPS``; ``fps`` from the config, then 30, where the file has none) against the context clock's
monotonic time. At the end of a file the source rewinds (``loop``) or raises :class:`SourceEnded`.

Timeouts: a read of a *file* honours ``timeout_s`` while it waits for the pacing; a read of a live device
blocks inside OpenCV, which cannot be interrupted, so ``timeout_s`` is not enforced there (V4L2 gives up by
itself after about 10 s; a capture worker watches for stale frames regardless).

Threading: driven from one capture thread (not thread-safe), like every source.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal, cast

import cv2
import numpy as np
from pydantic import Field, field_validator

from vlacell.camera.sources.base import (
    ChannelOrder,
    FrameSource,
    RawFrame,
    SourceConfig,
    SourceContext,
    SourceEnded,
    SourceError,
    register_source,
)

_LOG = logging.getLogger(__name__)

Image = np.ndarray[Any, np.dtype[np.uint8]]

ApiPreference = Literal["any", "v4l2", "ffmpeg", "gstreamer", "images", "dshow", "msmf", "avfoundation"]

#: ``api_preference`` names -> OpenCV capture backends
API_PREFERENCES: dict[ApiPreference, int] = {
    "any": cv2.CAP_ANY,
    "v4l2": cv2.CAP_V4L2,
    "ffmpeg": cv2.CAP_FFMPEG,
    "gstreamer": cv2.CAP_GSTREAMER,
    "images": cv2.CAP_IMAGES,
    "dshow": cv2.CAP_DSHOW,
    "msmf": cv2.CAP_MSMF,
    "avfoundation": cv2.CAP_AVFOUNDATION,
}

#: frame rate assumed for a video file that reports none and a config without ``fps``
DEFAULT_FILE_FPS = 30.0


class OpenCvSource(FrameSource):
    """One ``cv2.VideoCapture`` device (see the module docstring). Not thread-safe.

    ``sleep`` (seconds) is how file playback waits; tests pass one that advances a ``ManualClock``.
    """

    def __init__(
        self, config: OpenCvConfig, context: SourceContext, *, sleep: Callable[[float], None] = time.sleep
    ) -> None:
        """Store the configuration; nothing is opened until :meth:`open`."""
        self.config = config
        self.context = context
        self._sleep = sleep
        self._capture: cv2.VideoCapture | None = None
        self._is_file = isinstance(config.device, str) and Path(config.device).is_file()
        self._period_ns: int | None = None
        self._next_due_ns = 0
        self._sequence = 0
        self._size: tuple[int, int] | None = None

    @property
    def is_file(self) -> bool:
        """Whether the device is a video file (paced and looped), as found at construction / :meth:`open`."""
        return self._is_file

    @property
    def nominal_size(self) -> tuple[int, int] | None:
        """(width, height) the open device reports, else the configured request (None if not both given)."""
        if self._size is not None:
            return self._size
        if self.config.width_px is not None and self.config.height_px is not None:
            return self.config.width_px, self.config.height_px
        return None

    def open(self) -> None:
        """Open (or re-open) the device and apply the size / rate requests. Raises :class:`SourceError` naming
        the device and the likely reason when OpenCV cannot open it."""
        self.close()
        config = self.config
        device = config.device
        self._is_file = isinstance(device, str) and Path(device).is_file()
        api = API_PREFERENCES[config.api_preference or "any"]
        capture = cv2.VideoCapture(device, api)
        if not capture.isOpened():
            capture.release()
            raise SourceError(
                f"cannot open camera {device!r} ({config.api_preference or 'any'}): {self._why()}"
            )
        if not self._is_file:
            for prop, value in (
                (cv2.CAP_PROP_FRAME_WIDTH, config.width_px),
                (cv2.CAP_PROP_FRAME_HEIGHT, config.height_px),
                (cv2.CAP_PROP_FPS, config.fps),
            ):
                if value is not None and not capture.set(prop, float(value)):
                    _LOG.warning("camera %r did not accept property %d = %s", device, prop, value)
        width = int(capture.get(cv2.CAP_PROP_FRAME_WIDTH))
        height = int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
        self._size = (width, height) if width > 0 and height > 0 else None
        requested = (config.width_px, config.height_px)
        if self._size is not None and None not in requested and self._size != requested:
            _LOG.warning(
                "camera %r delivers %dx%d, not the requested %sx%s", device, width, height, *requested
            )
        self._period_ns = None
        if self._is_file and config.realtime:
            file_fps = capture.get(cv2.CAP_PROP_FPS)
            fps = file_fps if math.isfinite(file_fps) and file_fps > 0 else (config.fps or DEFAULT_FILE_FPS)
            self._period_ns = round(1e9 / fps)
        self._next_due_ns = self.context.clock.monotonic_ns()
        self._capture = capture

    def _why(self) -> str:
        device = self.config.device
        if isinstance(device, int):
            return "no such camera index, or it is busy / not permitted"
        if "://" in device:
            return "the stream did not answer or is not a video stream OpenCV can decode"
        if not Path(device).exists():
            return "no such file or device"
        return "not a video OpenCV can decode (or the device is busy / not permitted)"

    def close(self) -> None:
        """Release the device (idempotent)."""
        if self._capture is not None:
            self._capture.release()
            self._capture = None

    def read(self, timeout_s: float) -> RawFrame:
        """The next frame (BGR unless the config says otherwise). Raises :class:`SourceEnded` at the end of a
        non-looping file; :class:`SourceError` when not open, on a read failure, or (files only) when the
        paced frame is not due within ``timeout_s``; ``ValueError`` for a negative or non-finite timeout."""
        if not math.isfinite(timeout_s) or timeout_s < 0:
            raise ValueError(f"timeout_s is a finite number >= 0, got {timeout_s}")
        capture = self._capture
        if capture is None:
            raise SourceError(f"camera {self.config.device!r} is not open")
        if self._period_ns is not None:
            self._pace(self._period_ns, timeout_s)
        ok, pixels = capture.read()
        if not ok and self._is_file:
            if not self.config.loop:
                raise SourceEnded(f"end of video file {self.config.device!r}")
            capture.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, pixels = capture.read()
            if not ok:
                raise SourceError(f"cannot rewind video file {self.config.device!r} (no frames?)")
        if not ok:
            raise SourceError(f"camera {self.config.device!r} returned no frame (disconnected?)")
        frame = RawFrame(
            pixels=_three_channels(pixels, self.config.device),
            capture_ns=self.context.clock.now_ns(),
            order=self.config.order,
            sequence=self._sequence,
        )
        self._sequence += 1
        return frame

    def _pace(self, period_ns: int, timeout_s: float) -> None:
        clock = self.context.clock
        wait_ns = self._next_due_ns - clock.monotonic_ns()
        if wait_ns > timeout_s * 1e9:
            self._sleep(timeout_s)
            raise SourceError(f"video file {self.config.device!r}: no frame within {timeout_s} s")
        if wait_ns > 0:
            self._sleep(wait_ns / 1e9)
        now_ns = clock.monotonic_ns()
        following = self._next_due_ns + period_ns
        self._next_due_ns = following if following > now_ns else now_ns + period_ns


def _three_channels(pixels: np.ndarray[Any, Any], device: int | str) -> Image:
    """A frame as uint8 (H, W, 3): grey expanded, a fourth channel dropped. Raises :class:`SourceError`."""
    if pixels.dtype != np.uint8:
        raise SourceError(f"camera {device!r} delivers {pixels.dtype} frames, expected uint8")
    if pixels.ndim == 2 or (pixels.ndim == 3 and pixels.shape[2] == 1):
        return cast(Image, cv2.cvtColor(pixels, cv2.COLOR_GRAY2BGR))
    if pixels.ndim == 3 and pixels.shape[2] == 4:
        return cast(Image, cv2.cvtColor(pixels, cv2.COLOR_BGRA2BGR))
    if pixels.ndim != 3 or pixels.shape[2] != 3:
        raise SourceError(f"camera {device!r} delivers frames of shape {pixels.shape}, expected (H, W, 3)")
    return pixels


@register_source("opencv", OpenCvSource)
class OpenCvConfig(SourceConfig):
    """Configuration of the ``opencv`` source.

    - ``device``: a USB camera index (a string of digits counts as one), an RTSP / HTTP URL, a video file
      path, or anything else ``cv2.VideoCapture`` opens (a ``/dev/video*`` path, a GStreamer pipeline).
    - ``width_px`` / ``height_px`` / ``fps``: requests applied with ``CAP_PROP_*`` to live devices (a device
      may deliver something else: the pipeline is checked against the size actually delivered); ``fps`` is
      also the playback rate of a file that reports none.
    - ``loop``: video files rewind at the end instead of raising :class:`SourceEnded`.
    - ``realtime``: video files are paced at their own frame rate (False: as fast as they decode).
    - ``order``: the channel order the device delivers (OpenCV converts to BGR).
    - ``api_preference``: force one OpenCV backend (None: OpenCV picks).
    """

    type: Literal["opencv"] = "opencv"
    device: int | str
    width_px: int | None = Field(default=None, gt=0)
    height_px: int | None = Field(default=None, gt=0)
    fps: float | None = Field(default=None, gt=0, le=1000)
    loop: bool = False
    realtime: bool = True
    order: ChannelOrder = ChannelOrder.BGR
    api_preference: ApiPreference | None = None

    @field_validator("device")
    @classmethod
    def _index_as_int(cls, value: int | str) -> int | str:
        if isinstance(value, str):
            if not value.strip():
                raise ValueError("device is a camera index, a URL or a path, got an empty string")
            if value.strip().isdigit():
                return int(value)
        return value
