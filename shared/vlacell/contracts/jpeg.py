"""JPEG encoding of RGB frames (what the camera service ships) and decoding back to RGB (tests, snapshots).

OpenCV's codecs work in BGR: :func:`encode_jpeg` swaps the channels before encoding and :func:`decode_jpeg`
decodes straight to RGB, so callers only ever see RGB. Both are pure functions and thread-safe (OpenCV
releases the GIL while coding, so encoders on several capture threads run in parallel).
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

Image = np.ndarray[Any, np.dtype[np.uint8]]

#: the two bytes every JPEG stream starts with (Start Of Image)
JPEG_SOI = b"\xff\xd8"


def encode_jpeg(rgb: Image, quality: int) -> bytes:
    """``rgb`` (uint8 (H, W, 3), RGB order) as a baseline JPEG at ``quality`` (1..100, OpenCV's scale).

    Raises ``ValueError`` for a quality outside 1..100, an image that is not a non-empty uint8 (H, W, 3)
    array, or an encoder failure.
    """
    if isinstance(quality, bool) or not isinstance(quality, int | np.integer) or not 1 <= quality <= 100:
        raise ValueError(f"JPEG quality is an integer 1..100, got {quality!r}")
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3 or 0 in rgb.shape:
        raise ValueError(f"JPEG input is a non-empty uint8 (H, W, 3) RGB array, got {rgb.dtype} {rgb.shape}")
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    ok, buffer = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError(f"OpenCV could not encode a {rgb.shape[1]}x{rgb.shape[0]} image as JPEG")
    return buffer.tobytes()


def decode_jpeg(data: bytes | bytearray | memoryview) -> Image:
    """A JPEG stream decoded to a uint8 (H, W, 3) RGB array (grey JPEGs are expanded to three channels).

    Raises ``ValueError`` for data that does not start with the JPEG SOI marker or does not decode.
    """
    raw = np.frombuffer(data, dtype=np.uint8)
    if raw.size < 4 or raw[:2].tobytes() != JPEG_SOI:
        raise ValueError(f"not a JPEG stream ({raw.size} bytes, no SOI marker)")
    image = cv2.imdecode(raw, cv2.IMREAD_COLOR_RGB)
    if image is None:
        raise ValueError(f"corrupt JPEG stream ({raw.size} bytes)")
    return np.asarray(image, dtype=np.uint8)
