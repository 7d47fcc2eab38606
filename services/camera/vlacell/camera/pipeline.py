"""Per-camera image pipeline: colour conversion -> rotation -> crop -> resize, always ending in RGB.

The steps are pure functions on uint8 (H, W, 3) arrays (:func:`to_rgb`, :func:`rotate`, :func:`crop`,
:func:`resize`); :class:`Pipeline` validates a :class:`PipelineConfig` against the input size once and then
applies the whole recipe per frame.

Conventions:

- Sizes are ``(width, height)`` in pixels (``*_px``), like OpenCV; array shapes are ``(rows, cols, 3)``.
- :class:`Rotation` names the turn as seen when viewing the image normally: ``cw90`` turns the picture
  90 degrees clockwise, so the top-left corner goes to the top-right (``np.rot90(x, k=-1)``).
- :class:`Crop` is half-open pixel indices, like numpy slices, in the image *after* rotation.

:meth:`Pipeline.apply` gives exactly the result of the documented order but computes it cheaper: it crops the
raw frame first (the crop box mapped back through the rotation: a view, no copy), rotates and resizes only the
kept pixels, and swaps channels last (all three commute with a per-pixel channel swap).

Threading: the functions and :class:`Pipeline` hold no mutable state; one pipeline may be shared by threads.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Any, cast

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, field_validator, model_validator

from vlacell.camera.sources.base import ChannelOrder, RawFrame

Image = np.ndarray[Any, np.dtype[np.uint8]]


class Rotation(StrEnum):
    """A turn of the picture as seen when viewing it normally (``cw90`` = 90 degrees clockwise)."""

    NONE = "none"
    CW90 = "cw90"
    CCW90 = "ccw90"
    R180 = "180"


class Interpolation(StrEnum):
    """Resize interpolation: ``area`` (best for shrinking), ``linear``, ``nearest``."""

    AREA = "area"
    LINEAR = "linear"
    NEAREST = "nearest"


_CV_ROTATE = {
    Rotation.CW90: cv2.ROTATE_90_CLOCKWISE,
    Rotation.CCW90: cv2.ROTATE_90_COUNTERCLOCKWISE,
    Rotation.R180: cv2.ROTATE_180,
}
_CV_INTERPOLATION = {
    Interpolation.AREA: cv2.INTER_AREA,
    Interpolation.LINEAR: cv2.INTER_LINEAR,
    Interpolation.NEAREST: cv2.INTER_NEAREST,
}


class Crop(BaseModel):
    """A crop box in pixel indices of the rotated image: ``rows=(start, stop)``, ``cols=(start, stop)``,
    half-open like numpy slices. Raises ``ValueError`` (pydantic) for a negative start or an empty range."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    rows: tuple[int, int]
    cols: tuple[int, int]

    @field_validator("rows", "cols")
    @classmethod
    def _non_empty(cls, value: tuple[int, int]) -> tuple[int, int]:
        start, stop = value
        if start < 0 or stop <= start:
            raise ValueError(f"a crop range is start:stop with 0 <= start < stop, got {start}:{stop}")
        return value

    @property
    def size_px(self) -> tuple[int, int]:
        """(width, height) of the cropped image."""
        return self.cols[1] - self.cols[0], self.rows[1] - self.rows[0]


class PipelineConfig(BaseModel):
    """One camera's recipe, applied in this order: colour (``input_order`` -> RGB), ``rotation``, ``crop``
    (indices of the rotated image), ``resize_px`` ((width, height); None keeps the size)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    input_order: ChannelOrder = ChannelOrder.BGR
    rotation: Rotation = Rotation.NONE
    crop: Crop | None = None
    resize_px: tuple[int, int] | None = None
    resize_interpolation: Interpolation = Interpolation.AREA

    @field_validator("rotation", mode="before")
    @classmethod
    def _rotation_number(cls, value: Any) -> Any:
        # YAML reads an unquoted `rotation: 180` as an int
        return str(value) if isinstance(value, int) and not isinstance(value, bool) else value

    @model_validator(mode="after")
    def _positive_resize(self) -> PipelineConfig:
        if self.resize_px is not None and min(self.resize_px) <= 0:
            raise ValueError(f"resize_px is (width, height) > 0, got {self.resize_px}")
        return self


def _check_image(pixels: np.ndarray[Any, Any]) -> None:
    if pixels.dtype != np.uint8 or pixels.ndim != 3 or pixels.shape[2] != 3 or 0 in pixels.shape:
        raise ValueError(f"an image is a non-empty uint8 (H, W, 3) array, got {pixels.dtype} {pixels.shape}")


def to_rgb(pixels: Image, order: ChannelOrder) -> Image:
    """``pixels`` in RGB order: BGR is converted (a new array), RGB is returned as is (no copy).

    Raises ``ValueError`` for anything but a uint8 (H, W, 3) array.
    """
    _check_image(pixels)
    if order == ChannelOrder.RGB:
        return pixels
    return cast(Image, cv2.cvtColor(pixels, cv2.COLOR_BGR2RGB))


def rotate(pixels: Image, rotation: Rotation) -> Image:
    """``pixels`` turned by ``rotation`` (``cw90``: top-left corner -> top-right, same as ``np.rot90(k=-1)``).

    A 90 degree turn swaps width and height. ``none`` returns ``pixels`` as is. Raises ``ValueError`` for
    anything but a uint8 (H, W, 3) array.
    """
    _check_image(pixels)
    if rotation == Rotation.NONE:
        return pixels
    return cast(Image, cv2.rotate(pixels, _CV_ROTATE[rotation]))


def crop(pixels: Image, box: Crop) -> Image:
    """The ``box`` part of ``pixels`` (a view, not a copy). Raises ``ValueError`` if the box is not inside."""
    _check_image(pixels)
    _check_inside(box, width_px=pixels.shape[1], height_px=pixels.shape[0], what="image")
    return pixels[box.rows[0] : box.rows[1], box.cols[0] : box.cols[1]]


def resize(
    pixels: Image, size_px: tuple[int, int], interpolation: Interpolation = Interpolation.AREA
) -> Image:
    """``pixels`` scaled to ``size_px`` = (width, height); returned as is when already that size.

    Raises ``ValueError`` for a non-positive size or anything but a uint8 (H, W, 3) array.
    """
    _check_image(pixels)
    width, height = size_px
    if width <= 0 or height <= 0:
        raise ValueError(f"a resize target is (width, height) > 0, got {size_px}")
    if (pixels.shape[1], pixels.shape[0]) == (width, height):
        return pixels
    return cast(Image, cv2.resize(pixels, (width, height), interpolation=_CV_INTERPOLATION[interpolation]))


def _check_inside(box: Crop, *, width_px: int, height_px: int, what: str) -> None:
    for name, (start, stop), limit in (("rows", box.rows, height_px), ("cols", box.cols, width_px)):
        if stop > limit:
            raise ValueError(f"crop {name} {start}:{stop} outside the {what} of {limit} {name}")


def rotated_size_px(size_px: tuple[int, int], rotation: Rotation) -> tuple[int, int]:
    """(width, height) of a ``size_px`` image after ``rotation`` (90 degree turns swap them)."""
    if rotation in (Rotation.CW90, Rotation.CCW90):
        return size_px[1], size_px[0]
    return size_px


def _source_box(box: Crop, rotation: Rotation, width_px: int, height_px: int) -> tuple[slice, slice]:
    """The (rows, cols) slices of the *unrotated* ``width_px`` x ``height_px`` image that ``rotation`` turns
    into exactly ``box`` of the rotated image."""
    (r0, r1), (c0, c1) = box.rows, box.cols
    if rotation == Rotation.CW90:  # rotated[r, c] = source[H - 1 - c, r]
        return slice(height_px - c1, height_px - c0), slice(r0, r1)
    if rotation == Rotation.CCW90:  # rotated[r, c] = source[c, W - 1 - r]
        return slice(c0, c1), slice(width_px - r1, width_px - r0)
    if rotation == Rotation.R180:  # rotated[r, c] = source[H - 1 - r, W - 1 - c]
        return slice(height_px - r1, height_px - r0), slice(width_px - c1, width_px - c0)
    return slice(r0, r1), slice(c0, c1)


class Pipeline:
    """A :class:`PipelineConfig` checked against one input size, applied per frame. Stateless (thread-safe).

    Raises ``ValueError`` at construction for a non-positive input size or a crop outside the rotated image.
    """

    def __init__(self, config: PipelineConfig, input_size_px: tuple[int, int]) -> None:
        width, height = input_size_px
        if width <= 0 or height <= 0:
            raise ValueError(f"the input size is (width, height) > 0, got {input_size_px}")
        self.config = config
        self.input_size_px = (width, height)
        rot_w, rot_h = rotated_size_px(self.input_size_px, config.rotation)
        size = (rot_w, rot_h)
        rows, cols = slice(0, height), slice(0, width)
        if config.crop is not None:
            _check_inside(config.crop, width_px=rot_w, height_px=rot_h, what="rotated image")
            rows, cols = _source_box(config.crop, config.rotation, width, height)
            size = config.crop.size_px
        self._rows, self._cols = rows, cols
        self._cropping = config.crop is not None and config.crop.size_px != (rot_w, rot_h)
        self._resize = config.resize_px if config.resize_px not in (None, size) else None
        #: (width, height) of every image :meth:`apply` returns
        self.output_size_px: tuple[int, int] = config.resize_px or size

    def apply(self, raw: RawFrame) -> Image:
        """The frame through the recipe: a C-contiguous uint8 RGB (H, W, 3) array of :attr:`output_size_px`.

        It may share memory with ``raw.pixels`` when the recipe changes nothing (RGB input, no rotation, no
        crop, no resize); treat both as read-only. Raises ``ValueError`` when the frame's size differs from
        the pipeline's input size, when it is not uint8 (H, W, 3), or when ``raw.order`` differs from
        ``config.input_order`` (a misconfigured camera: converting anyway would silently swap red and blue).
        """
        pixels = raw.pixels
        _check_image(pixels)
        if (pixels.shape[1], pixels.shape[0]) != self.input_size_px:
            raise ValueError(
                f"frame of {pixels.shape[1]}x{pixels.shape[0]} px, the pipeline expects "
                f"{self.input_size_px[0]}x{self.input_size_px[1]}"
            )
        if raw.order != self.config.input_order:
            raise ValueError(
                f"frame is {raw.order} but the pipeline's input_order is {self.config.input_order}: "
                "make the source's order and the pipeline's input_order agree"
            )
        if self._cropping:
            pixels = pixels[self._rows, self._cols]
        pixels = rotate(pixels, self.config.rotation)
        if self._resize is not None:
            pixels = resize(pixels, self._resize, self.config.resize_interpolation)
        if self.config.input_order == ChannelOrder.BGR:
            return cast(Image, cv2.cvtColor(pixels, cv2.COLOR_BGR2RGB))  # a new C-contiguous array
        return np.ascontiguousarray(pixels)

    def apply_stepwise(self, raw: RawFrame) -> Image:
        """The recipe step by step in the documented order (reference for :meth:`apply`; slower)."""
        pixels = rotate(to_rgb(raw.pixels, raw.order), self.config.rotation)
        if self.config.crop is not None:
            pixels = crop(pixels, self.config.crop)
        if self.config.resize_px is not None:
            pixels = resize(pixels, self.config.resize_px, self.config.resize_interpolation)
        return np.ascontiguousarray(pixels)
