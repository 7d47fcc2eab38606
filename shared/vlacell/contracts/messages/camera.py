"""Camera messages: single device frames and synchronised frame sets."""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated, Self

import numpy as np
from pydantic import Field, model_validator

from vlacell.contracts.limits import MAX_CAMERAS, MAX_IMAGE_SIDE_PX
from vlacell.contracts.messages.base import Message, NDArray, register

_UINT8 = np.dtype(np.uint8)


class PixelFormat(StrEnum):
    """How a frame's pixels travel: raw 8-bit RGB (H x W x 3 uint8) or a JPEG bitstream."""

    RGB8 = "rgb8"
    JPEG = "jpeg"


@register
class CameraFrame(Message):
    """One image from one camera. ``header.stamp_ns`` is the capture time (ns since the epoch).

    Exactly one of ``pixels`` (``rgb8``: uint8 array of shape ``(height_px, width_px, 3)``) and ``jpeg``
    (``jpeg``: the encoded bitstream) is set, matching ``pixel_format``.
    """

    SCHEMA = "vlacell.camera.CameraFrame"
    VERSION = 1

    camera: str = Field(min_length=1, max_length=64)
    width_px: int = Field(gt=0, le=MAX_IMAGE_SIDE_PX)
    height_px: int = Field(gt=0, le=MAX_IMAGE_SIDE_PX)
    pixel_format: PixelFormat
    pixels: NDArray | None = None
    jpeg: bytes | None = None

    @model_validator(mode="after")
    def _check_pixels(self) -> Self:
        if self.pixel_format is PixelFormat.RGB8:
            if self.pixels is None or self.jpeg is not None:
                raise ValueError("rgb8 frames carry `pixels` and no `jpeg`")
            want = (self.height_px, self.width_px, 3)
            if self.pixels.dtype != _UINT8 or self.pixels.shape != want:
                raise ValueError(
                    f"rgb8 pixels must be uint8 {want}, got {self.pixels.dtype} {self.pixels.shape}"
                )
        else:
            if self.jpeg is None or self.pixels is not None:
                raise ValueError("jpeg frames carry `jpeg` and no `pixels`")
            if not self.jpeg.startswith(b"\xff\xd8"):
                raise ValueError("jpeg bitstream does not start with the SOI marker")
        return self


@register
class FrameSet(Message):
    """The newest frame of every configured camera at one output tick.

    ``header.stamp_ns`` is the tick time. ``complete`` is False when any required camera has no fresh frame;
    ``missing`` then names each such camera with the reason (e.g. ``"stale: last frame 412 ms old"``), and
    that camera's frame is absent from ``frames`` rather than silently reused.
    """

    SCHEMA = "vlacell.camera.FrameSet"
    VERSION = 1

    frames: tuple[CameraFrame, ...] = Field(max_length=MAX_CAMERAS)
    complete: bool
    missing: dict[str, Annotated[str, Field(max_length=500)]] = Field(
        default_factory=dict, max_length=MAX_CAMERAS
    )

    @model_validator(mode="after")
    def _check_consistency(self) -> Self:
        names = [f.camera for f in self.frames]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate camera in frame set: {names}")
        if self.complete == bool(self.missing):
            raise ValueError("a frame set is complete exactly when nothing is missing")
        overlap = set(names) & set(self.missing)
        if overlap:
            raise ValueError(f"cameras both present and missing: {sorted(overlap)}")
        return self
