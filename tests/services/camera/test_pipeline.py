"""The camera pipeline: each step against known pixels, the reference top recipe, impossible configs."""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import pytest
import yaml
from pydantic import ValidationError

from tests.harness.paths import CAMERA_EXAMPLES
from vlacell.camera.pipeline import (
    Crop,
    Interpolation,
    Pipeline,
    PipelineConfig,
    Rotation,
    crop,
    resize,
    rotate,
    rotated_size_px,
    to_rgb,
)
from vlacell.camera.sources.base import ChannelOrder, RawFrame

EXAMPLE = CAMERA_EXAMPLES / "reference_top.yaml"

Image = np.ndarray[Any, np.dtype[np.uint8]]


def frame(pixels: Image, order: ChannelOrder = ChannelOrder.BGR) -> RawFrame:
    return RawFrame(pixels=pixels, capture_ns=0, order=order, sequence=0)


def coordinates(height: int, width: int) -> Image:
    """An image whose pixel (r, c) is (r, c, 7): every pixel names where it came from."""
    rows, cols = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
    return np.stack([rows, cols, np.full_like(rows, 7)], axis=-1).astype(np.uint8)


def where(image: Image, r: int, c: int) -> tuple[int, int]:
    """(row, col) of the source pixel that landed at (r, c) of a transformed :func:`coordinates` image."""
    return int(image[r, c, 0]), int(image[r, c, 1])


# -- colour ------------------------------------------------------------------------------------------------


def test_bgr_blue_and_red_become_rgb_blue_and_red() -> None:
    bgr = np.zeros((2, 2, 3), dtype=np.uint8)
    bgr[0, 0] = (255, 0, 0)  # BGR: pure blue
    bgr[1, 1] = (0, 0, 255)  # BGR: pure red
    rgb = to_rgb(bgr, ChannelOrder.BGR)
    assert tuple(rgb[0, 0]) == (0, 0, 255)  # RGB: pure blue
    assert tuple(rgb[1, 1]) == (255, 0, 0)  # RGB: pure red
    assert tuple(bgr[0, 0]) == (255, 0, 0)  # the input is left alone


def test_rgb_input_passes_through_untouched() -> None:
    rgb = np.zeros((2, 3, 3), dtype=np.uint8)
    rgb[0, 0] = (255, 0, 0)
    assert to_rgb(rgb, ChannelOrder.RGB) is rgb


@pytest.mark.parametrize(
    "bad", [np.zeros((4, 4), np.uint8), np.zeros((4, 4, 4), np.uint8), np.zeros((4, 4, 3), np.float32)]
)
def test_steps_refuse_non_images(bad: np.ndarray[Any, Any]) -> None:
    with pytest.raises(ValueError, match="uint8"):
        to_rgb(bad, ChannelOrder.BGR)
    with pytest.raises(ValueError, match="uint8"):
        rotate(bad, Rotation.CW90)


# -- rotation: 3 rows x 4 cols, each pixel names its origin ------------------------------------------------

H, W = 3, 4


def test_cw90_turns_the_picture_clockwise() -> None:
    out = rotate(coordinates(H, W), Rotation.CW90)
    assert out.shape == (W, H, 3)
    assert where(out, 0, H - 1) == (0, 0)  # top-left -> top-right
    assert where(out, W - 1, H - 1) == (0, W - 1)  # top-right -> bottom-right
    assert where(out, W - 1, 0) == (H - 1, W - 1)  # bottom-right -> bottom-left
    assert where(out, 0, 0) == (H - 1, 0)  # bottom-left -> top-left
    assert np.array_equal(out, np.rot90(coordinates(H, W), k=-1))


def test_ccw90_turns_the_picture_counter_clockwise() -> None:
    out = rotate(coordinates(H, W), Rotation.CCW90)
    assert out.shape == (W, H, 3)
    assert where(out, W - 1, 0) == (0, 0)  # top-left -> bottom-left
    assert where(out, 0, 0) == (0, W - 1)  # top-right -> top-left
    assert where(out, 0, H - 1) == (H - 1, W - 1)  # bottom-right -> top-right
    assert np.array_equal(out, np.rot90(coordinates(H, W), k=1))


def test_180_and_none() -> None:
    out = rotate(coordinates(H, W), Rotation.R180)
    assert out.shape == (H, W, 3)
    assert where(out, H - 1, W - 1) == (0, 0)  # top-left -> bottom-right
    assert where(out, 0, 0) == (H - 1, W - 1)
    image = coordinates(H, W)
    assert rotate(image, Rotation.NONE) is image


def test_rotated_size() -> None:
    assert rotated_size_px((1280, 720), Rotation.CW90) == (720, 1280)
    assert rotated_size_px((1280, 720), Rotation.CCW90) == (720, 1280)
    assert rotated_size_px((1280, 720), Rotation.R180) == (1280, 720)


def test_rotation_parses_names_and_an_unquoted_180() -> None:
    assert PipelineConfig.model_validate({"rotation": 180}).rotation is Rotation.R180
    assert PipelineConfig.model_validate({"rotation": "cw90"}).rotation is Rotation.CW90
    with pytest.raises(ValidationError):
        PipelineConfig.model_validate({"rotation": 90})


# -- crop and resize ---------------------------------------------------------------------------------------


def test_crop_keeps_exactly_the_half_open_box() -> None:
    image = coordinates(6, 8)
    out = crop(image, Crop(rows=(1, 3), cols=(5, 8)))
    assert out.shape == (2, 3, 3)
    assert where(out, 0, 0) == (1, 5)
    assert where(out, 1, 2) == (2, 7)
    assert np.shares_memory(out, image)  # a view


def test_crop_outside_the_image_is_refused() -> None:
    with pytest.raises(ValueError, match="crop cols 5:9 outside the image of 8 cols"):
        crop(coordinates(6, 8), Crop(rows=(0, 6), cols=(5, 9)))


@pytest.mark.parametrize("rows", [(3, 3), (4, 2), (-1, 2)])
def test_empty_or_negative_crop_ranges_are_refused(rows: tuple[int, int]) -> None:
    with pytest.raises(ValidationError, match="start < stop"):
        Crop(rows=rows, cols=(0, 1))


def test_resize_gives_the_requested_width_and_height() -> None:
    image = np.zeros((4, 6, 3), dtype=np.uint8)
    image[:2, :3] = 200  # top-left quarter
    out = resize(image, (3, 2), Interpolation.AREA)
    assert out.shape == (2, 3, 3)  # (width 3, height 2)
    assert tuple(out[0, 0]) == (200, 200, 200) and tuple(out[1, 2]) == (0, 0, 0)
    assert resize(image, (12, 8), Interpolation.NEAREST).shape == (8, 12, 3)
    assert resize(image, (6, 4)) is image
    with pytest.raises(ValueError, match="> 0"):
        resize(image, (0, 4))


# -- the whole pipeline ------------------------------------------------------------------------------------


CROPS = [None, Crop(rows=(1, 5), cols=(2, 3)), Crop(rows=(0, 3), cols=(0, 3)), Crop(rows=(2, 4), cols=(1, 2))]


@pytest.mark.parametrize(
    ("rotation", "box", "resize_px", "order"),
    list(itertools.product(Rotation, CROPS, [None, (5, 2)], ChannelOrder)),
)
def test_fast_path_equals_the_documented_order(
    rotation: Rotation, box: Crop | None, resize_px: tuple[int, int] | None, order: ChannelOrder
) -> None:
    pixels = np.random.default_rng(1).integers(0, 256, (5, 6, 3), dtype=np.uint8)  # 6 wide, 5 high
    config = PipelineConfig(input_order=order, rotation=rotation, crop=box, resize_px=resize_px)
    pipeline = Pipeline(config, input_size_px=(6, 5))
    out = pipeline.apply(frame(pixels, order))
    assert np.array_equal(out, pipeline.apply_stepwise(frame(pixels, order)))
    assert out.dtype == np.uint8 and out.flags.c_contiguous
    assert (out.shape[1], out.shape[0]) == pipeline.output_size_px


def reference_image() -> Image:
    """1280x720 BGR with distinct markers; the left 560 columns are green (all cropped away)."""
    image = np.zeros((720, 1280, 3), dtype=np.uint8)
    image[:, :560] = (0, 255, 0)
    image[0, 1279] = (255, 0, 0)  # top-right: BGR blue
    image[719, 1279] = (0, 0, 255)  # bottom-right: BGR red
    image[0, 560] = (10, 20, 30)  # top row, first kept column
    image[719, 560] = (40, 50, 60)  # bottom row, first kept column
    image[360, 920] = (70, 80, 90)
    return image


def test_reference_top_recipe_from_the_example_file() -> None:
    entry = yaml.safe_load(EXAMPLE.read_text())["cameras"][0]
    assert entry["name"] == "top"
    pipeline = Pipeline(PipelineConfig.model_validate(entry["pipeline"]), input_size_px=(1280, 720))
    assert pipeline.output_size_px == (720, 720)
    image = reference_image()
    out = pipeline.apply(frame(image))
    assert out.shape == (720, 720, 3) and out.flags.c_contiguous
    # clockwise: the picture's top goes right, its right side goes to the bottom. Rotated (720 wide, 1280
    # high): source (r, c) -> (c, 719 - r); rows 560:1280 keep source columns 560:1280 (its right square).
    assert tuple(out[719, 719]) == (0, 0, 255)  # source top-right -> bottom-right, RGB blue
    assert tuple(out[719, 0]) == (255, 0, 0)  # source bottom-right -> bottom-left, RGB red
    assert tuple(out[0, 719]) == (30, 20, 10)  # source (0, 560) -> top-right
    assert tuple(out[0, 0]) == (60, 50, 40)  # source (719, 560) -> top-left
    assert tuple(out[360, 359]) == (90, 80, 70)  # source (360, 920) -> (920 - 560, 719 - 360)
    assert not np.any(np.all(out == (0, 255, 0), axis=-1))  # nothing of the cut-off green left
    expected = np.rot90(image[..., ::-1], k=-1)[560:1280, 0:720]  # independent numpy reference
    assert np.array_equal(out, expected)


def test_rgb_frames_from_the_sim_pass_through() -> None:
    pixels = np.random.default_rng(2).integers(0, 256, (4, 5, 3), dtype=np.uint8)
    pipeline = Pipeline(PipelineConfig(input_order=ChannelOrder.RGB), input_size_px=(5, 4))
    assert np.array_equal(pipeline.apply(frame(pixels, ChannelOrder.RGB)), pixels)


TOO_LOW = Crop(rows=(560, 1300), cols=(0, 720))


@pytest.mark.parametrize(
    ("rotation", "box", "message"),
    [
        (Rotation.NONE, TOO_LOW, "crop rows 560:1300 outside the rotated image of 720 rows"),
        (Rotation.CW90, TOO_LOW, "crop rows 560:1300 outside the rotated image of 1280 rows"),
        (
            Rotation.CW90,
            Crop(rows=(0, 720), cols=(0, 721)),
            "crop cols 0:721 outside the rotated image of 720 cols",
        ),
    ],
)
def test_crop_outside_the_rotated_image_is_refused(rotation: Rotation, box: Crop, message: str) -> None:
    with pytest.raises(ValueError, match=f"^{message}"):
        Pipeline(PipelineConfig(rotation=rotation, crop=box), input_size_px=(1280, 720))


def test_zero_sizes_are_refused() -> None:
    with pytest.raises(ValueError, match="input size"):
        Pipeline(PipelineConfig(), input_size_px=(0, 720))
    with pytest.raises(ValidationError, match="resize_px"):
        PipelineConfig(resize_px=(720, 0))


def test_apply_refuses_a_frame_of_another_size_or_order() -> None:
    pipeline = Pipeline(PipelineConfig(), input_size_px=(8, 6))
    with pytest.raises(ValueError, match="frame of 6x8 px, the pipeline expects 8x6"):
        pipeline.apply(frame(np.zeros((8, 6, 3), np.uint8)))
    with pytest.raises(ValueError, match="input_order"):
        pipeline.apply(frame(np.zeros((6, 8, 3), np.uint8), ChannelOrder.RGB))
