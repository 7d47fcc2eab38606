"""The ``synthetic`` and ``opencv`` camera sources (video files written here, no camera, no network)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from pydantic import ValidationError

from vlacell.camera.sources.base import (
    ChannelOrder,
    SourceContext,
    SourceEnded,
    SourceError,
    make_source,
    parse_source_config,
)
from vlacell.camera.sources.opencv import OpenCvConfig, OpenCvSource
from vlacell.camera.sources.synthetic import SyntheticConfig, SyntheticSource
from vlacell.core.clock import ManualClock

MS = 1_000_000


class FakeTime:
    """A ManualClock and a sleep that advances it (records every sleep)."""

    def __init__(self) -> None:
        self.clock = ManualClock()
        self.sleeps: list[float] = []

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.clock.advance(round(seconds * 1e9))


def synthetic(fake: FakeTime, **fields: object) -> SyntheticSource:
    return SyntheticSource(
        SyntheticConfig.model_validate(fields), SourceContext(clock=fake.clock), sleep=fake.sleep
    )


# -- synthetic ---------------------------------------------------------------------------------------------


def test_synthetic_is_registered() -> None:
    config = parse_source_config({"type": "synthetic", "width_px": 64, "height_px": 48})
    assert isinstance(config, SyntheticConfig)
    source = make_source(config)
    assert isinstance(source, SyntheticSource) and source.nominal_size == (64, 48)


def test_synthetic_frames_are_numbered_paced_and_stamped() -> None:
    fake = FakeTime()
    source = synthetic(fake, width_px=64, height_px=48, fps=10)
    source.open()
    frames = [source.read(1.0) for _ in range(5)]
    assert [f.sequence for f in frames] == [0, 1, 2, 3, 4]
    assert fake.clock.monotonic_ns() == 400 * MS  # first frame at open, then one per 100 ms
    assert [f.capture_ns - frames[0].capture_ns for f in frames] == [
        0,
        100 * MS,
        200 * MS,
        300 * MS,
        400 * MS,
    ]
    assert frames[0].capture_ns == fake.clock.now_ns() - 400 * MS  # wall time from the context clock
    assert all(f.pixels.shape == (48, 64, 3) and f.pixels.dtype == np.uint8 for f in frames)
    assert frames[0].order is ChannelOrder.RGB


def test_synthetic_timeout_and_late_reader() -> None:
    fake = FakeTime()
    source = synthetic(fake, width_px=32, height_px=24, fps=1)
    source.open()
    source.read(0.0)
    with pytest.raises(SourceError, match=r"no frame within 0\.25 s"):
        source.read(0.25)
    assert fake.clock.monotonic_ns() == 250 * MS  # it waited the timeout
    fake.clock.advance(5_000 * MS)  # the reader was away for 5 s: no burst of catch-up frames
    before = len(fake.sleeps)
    source.read(1.0)
    assert len(fake.sleeps) == before  # delivered at once
    source.read(2.0)
    assert fake.sleeps[-1] == pytest.approx(1.0)  # then one period later


def test_synthetic_bars_scroll_one_column_per_frame_in_the_configured_order() -> None:
    fake = FakeTime()
    rgb = synthetic(fake, width_px=640, height_px=480, fps=1000)
    rgb.open()
    first, second, third = (rgb.read(1.0).pixels for _ in range(3))
    assert tuple(first[-1, 440]) == (255, 0, 0)  # bar 5 of 8 (columns 400..479) is red
    assert tuple(first[-1, 0]) == (255, 255, 255)  # bar 0 is white
    assert np.array_equal(third[-1], np.roll(first[-1], 2, axis=0))  # scrolled right by two columns
    assert not np.array_equal(first[:20, :40], second[:20, :40])  # the burnt-in number changed
    assert first[0, 0].tolist() == [0, 0, 0]  # number box is black ...
    assert first[:40, :60].max() == 255  # ... with white digits
    bgr = synthetic(FakeTime(), width_px=640, height_px=480, order="bgr")
    bgr.open()
    frame = bgr.read(1.0)
    assert frame.order is ChannelOrder.BGR and tuple(frame.pixels[-1, 440]) == (0, 0, 255)


def test_synthetic_gradient() -> None:
    source = synthetic(FakeTime(), width_px=256, height_px=100, pattern="gradient")
    source.open()
    pixels = source.read(1.0).pixels
    assert tuple(pixels[99, 255]) == (255, 255, 128)  # frame 0: red grows right, green grows down
    assert tuple(pixels[99, 128]) == (128, 255, 128)


def test_synthetic_fail_after_frames_fails_once_then_recovers() -> None:
    fake = FakeTime()
    source = synthetic(fake, width_px=32, height_px=24, fps=100, fail_after_frames=3)
    source.open()
    assert [source.read(1.0).sequence for _ in range(3)] == [0, 1, 2]
    with pytest.raises(SourceError, match="simulated failure after 3 frames"):
        source.read(1.0)
    with pytest.raises(SourceError, match="not open"):
        source.read(1.0)
    source.open()
    assert [source.read(1.0).sequence for _ in range(8)] == list(range(3, 11))  # works again, keeps counting


def test_synthetic_paces_against_the_real_clock() -> None:
    source = make_source(SyntheticConfig(width_px=32, height_px=24, fps=100))
    source.open()
    start = time.monotonic()
    for _ in range(11):
        source.read(1.0)
    assert 0.05 < time.monotonic() - start < 2.0  # ten periods of 10 ms, generous bounds
    source.close()


def test_synthetic_refuses_misuse() -> None:
    source = synthetic(FakeTime())
    with pytest.raises(SourceError, match="not open"):
        source.read(1.0)
    source.open()
    with pytest.raises(ValueError, match="timeout_s"):
        source.read(-1.0)
    for bad in ({"fps": 0}, {"pattern": "noise"}, {"width_px": 0}, {"colour": "red"}):
        with pytest.raises(ValidationError):
            SyntheticConfig.model_validate(bad)


# -- opencv: video files written with cv2.VideoWriter (MJPG in .avi) -----------------------------------------

FRAMES, WIDTH, HEIGHT, FPS = 5, 64, 48, 10.0


@pytest.fixture
def video(tmp_path: Path) -> Path:
    """Five 64x48 frames at 10 fps: left half BGR blue, right half grey at 40 * (frame + 1)."""
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), FPS, (WIDTH, HEIGHT))
    assert writer.isOpened()
    for i in range(FRAMES):
        image = np.zeros((HEIGHT, WIDTH, 3), dtype=np.uint8)
        image[:, : WIDTH // 2] = (255, 0, 0)
        image[:, WIDTH // 2 :] = 40 * (i + 1)
        writer.write(image)
    writer.release()
    return path


def grey_level(pixels: np.ndarray[Any, np.dtype[np.uint8]]) -> int:
    """Which frame of the :func:`video` clip this is (0-based), from its right half."""
    return round(float(pixels[:, WIDTH // 2 + 4 :].mean()) / 40) - 1


def opencv(fake: FakeTime, device: str | int, **fields: object) -> OpenCvSource:
    config = OpenCvConfig.model_validate({"device": device, **fields})
    return OpenCvSource(config, SourceContext(clock=fake.clock), sleep=fake.sleep)


@pytest.mark.integration
def test_video_file_reads_every_frame_in_bgr_then_ends(video: Path) -> None:
    fake = FakeTime()
    source = opencv(fake, str(video))
    source.open()
    assert source.is_file and source.nominal_size == (WIDTH, HEIGHT)
    frames = [source.read(1.0) for _ in range(FRAMES)]
    with pytest.raises(SourceEnded, match="end of video file"):
        source.read(1.0)
    assert [f.sequence for f in frames] == list(range(FRAMES))
    assert [grey_level(f.pixels) for f in frames] == list(range(FRAMES))
    for f in frames:
        assert f.pixels.shape == (HEIGHT, WIDTH, 3) and f.order is ChannelOrder.BGR
        blue, green, red = (int(v) for v in f.pixels[HEIGHT // 2, 8])
        assert blue > 200 and green < 40 and red < 40  # BGR blue stays in channel 0
    # paced at the file's 10 fps like a live camera: 5 frames (+ the failed read) span 500 ms
    assert fake.clock.monotonic_ns() == 500 * MS
    assert frames[-1].capture_ns - frames[0].capture_ns == 400 * MS
    source.close()
    source.close()  # idempotent


@pytest.mark.integration
def test_video_file_loops_when_asked(video: Path) -> None:
    source = opencv(FakeTime(), str(video), loop=True, realtime=False)
    source.open()
    levels = [grey_level(source.read(1.0).pixels) for _ in range(2 * FRAMES + 2)]
    assert levels == [0, 1, 2, 3, 4, 0, 1, 2, 3, 4, 0, 1]
    source.close()


@pytest.mark.integration
def test_video_file_not_realtime_never_sleeps_and_reopens(video: Path) -> None:
    assert isinstance(
        make_source(parse_source_config({"type": "opencv", "device": str(video)})), OpenCvSource
    )
    fake = FakeTime()
    source = opencv(fake, str(video), realtime=False)
    source.open()
    for _ in range(FRAMES):
        source.read(1.0)
    source.open()  # re-open starts from the beginning
    assert grey_level(source.read(1.0).pixels) == 0
    assert fake.sleeps == []
    source.close()


@pytest.mark.integration
def test_paced_file_read_honours_the_timeout(video: Path) -> None:
    fake = FakeTime()
    source = opencv(fake, str(video))
    source.open()
    source.read(0.0)
    with pytest.raises(SourceError, match=r"no frame within 0\.05 s"):
        source.read(0.05)
    source.close()


def test_missing_file_names_the_device(tmp_path: Path) -> None:
    missing = tmp_path / "missing.avi"
    source = opencv(FakeTime(), str(missing))
    with pytest.raises(SourceError, match="no such file") as raised:
        source.open()
    assert str(missing) in str(raised.value)
    with pytest.raises(SourceError, match="not open"):
        source.read(1.0)


def test_missing_camera_index_names_the_device() -> None:
    source = opencv(FakeTime(), 97, api_preference="v4l2")
    with pytest.raises(SourceError, match="cannot open camera 97 "):
        source.open()


def test_opencv_config() -> None:
    assert OpenCvConfig.model_validate({"device": "3"}).device == 3  # a string of digits is an index
    assert OpenCvConfig.model_validate({"device": "rtsp://cam/1"}).device == "rtsp://cam/1"
    config = OpenCvConfig.model_validate({"device": 0, "width_px": 1280, "height_px": 720, "fps": 30})
    assert OpenCvSource(config, SourceContext()).nominal_size == (1280, 720)
    assert OpenCvSource(OpenCvConfig(device=0), SourceContext()).nominal_size is None
    for bad in ({"device": ""}, {"device": 0, "fps": 0}, {"device": 0, "api_preference": "x"}, {}):
        with pytest.raises(ValidationError):
            OpenCvConfig.model_validate(bad)
