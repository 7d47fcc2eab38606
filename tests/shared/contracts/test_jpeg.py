"""JPEG encoding of RGB frames and decoding back."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from vlacell.contracts.jpeg import JPEG_SOI, decode_jpeg, encode_jpeg


def psnr_db(a: np.ndarray[Any, Any], b: np.ndarray[Any, Any]) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float("inf") if mse == 0 else 10 * np.log10(255.0**2 / mse)


def smooth_image(height: int = 720, width: int = 720) -> np.ndarray[Any, np.dtype[np.uint8]]:
    rows, cols = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
    image = np.stack([cols * 255 // width, rows * 255 // height, (rows + cols) * 255 // (height + width)], -1)
    return image.astype(np.uint8)


def test_round_trip_keeps_the_picture() -> None:
    image = smooth_image()
    data = encode_jpeg(image, 90)
    assert data[:2] == JPEG_SOI and data[-2:] == b"\xff\xd9"
    decoded = decode_jpeg(data)
    assert decoded.shape == image.shape and decoded.dtype == np.uint8
    assert psnr_db(image, decoded) > 35.0
    assert len(encode_jpeg(image, 30)) < len(data)


def test_channels_stay_in_rgb_order() -> None:
    red = np.zeros((32, 32, 3), dtype=np.uint8)
    red[..., 0] = 255  # RGB red
    decoded = decode_jpeg(encode_jpeg(red, 95))
    assert decoded[..., 0].min() > 240 and decoded[..., 1:].max() < 15


@pytest.mark.parametrize("quality", [0, 101, -5, 1.5, True])
def test_quality_outside_1_to_100_is_refused(quality: Any) -> None:
    with pytest.raises(ValueError, match="quality"):
        encode_jpeg(smooth_image(8, 8), quality)


def test_quality_bounds_are_accepted() -> None:
    for quality in (1, 100):
        assert encode_jpeg(smooth_image(8, 8), quality)[:2] == JPEG_SOI


@pytest.mark.parametrize(
    "bad", [np.zeros((8, 8), np.uint8), np.zeros((8, 8, 3), np.float32), np.zeros((0, 8, 3), np.uint8)]
)
def test_non_images_are_refused(bad: np.ndarray[Any, Any]) -> None:
    with pytest.raises(ValueError, match="uint8"):
        encode_jpeg(bad, 90)


@pytest.mark.parametrize("data", [b"", b"not a jpeg", b"\xff\xd8\xff\xe0 truncated garbage"])
def test_bad_jpeg_data_is_refused(data: bytes) -> None:
    with pytest.raises(ValueError, match="JPEG"):
        decode_jpeg(data)
