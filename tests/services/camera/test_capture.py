"""Capture workers (threads, recovery, lazy pipeline, stats, stop) and the zenoh device-stream source."""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import AsyncIterator, Callable
from typing import Any

import numpy as np
import pytest

from tests.conftest import connector, listener
from vlacell.camera.capture import Backoff, CaptureWorker, WorkerState
from vlacell.camera.config import CameraConfig
from vlacell.camera.sources.base import (
    ChannelOrder,
    FrameSource,
    RawFrame,
    SourceContext,
    SourceError,
    make_source,
    parse_source_config,
)
from vlacell.camera.sources.zenoh import ZenohSource
from vlacell.contracts.jpeg import decode_jpeg, encode_jpeg
from vlacell.contracts.messages import CameraFrame, PixelFormat
from vlacell.contracts.topics import topic
from vlacell.core.bus import Bus

FAST = Backoff(initial_s=0.02, max_s=0.1)


def camera(name: str = "cam", source: dict[str, Any] | None = None, **extra: Any) -> CameraConfig:
    src = source or {"type": "synthetic", "width_px": 320, "height_px": 240, "fps": 60}
    return CameraConfig.model_validate({"name": name, "source": src, **extra})


def wait_until(predicate: Callable[[], bool], timeout_s: float = 5.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.005)


class Scripted(FrameSource):
    """A source that plays a script: each entry is a frame size (w, h) to deliver or an exception to raise."""

    def __init__(
        self, script: list[tuple[int, int] | BaseException], then: tuple[int, int] = (64, 48)
    ) -> None:
        self.script = list(script)
        self.then = then
        self.opens = 0
        self.closes = 0
        self.sequence = 0

    def open(self) -> None:
        self.opens += 1

    def read(self, timeout_s: float) -> RawFrame:
        time.sleep(0.002)
        item = self.script.pop(0) if self.script else self.then
        if isinstance(item, BaseException):
            raise item
        width, height = item
        self.sequence += 1
        return RawFrame(np.full((height, width, 3), self.sequence % 255, np.uint8), time.time_ns(),
                        ChannelOrder.RGB, self.sequence)  # fmt: skip

    def close(self) -> None:
        self.closes += 1

    @property
    def nominal_size(self) -> tuple[int, int] | None:
        return None


def test_backoff_doubles_up_to_the_maximum() -> None:
    delays = [Backoff(0.5, 10.0).delay_s(n) for n in range(7)]
    assert delays == [0.5, 1.0, 2.0, 4.0, 8.0, 10.0, 10.0]
    assert Backoff(0.5, 10.0).delay_s(10_000) == 10.0


@pytest.mark.timeout(20)
def test_worker_processes_frames_with_pipeline_and_jpeg() -> None:
    config = camera(
        pipeline={"rotation": "cw90", "crop": {"rows": [40, 280], "cols": [0, 240]}, "resize_px": [128, 128]},
        encoding="jpeg",
        jpeg_quality=85,
    )
    worker = CaptureWorker(config)
    assert worker.state is WorkerState.STARTING and worker.latest() is None
    worker.start()
    try:
        wait_until(lambda: worker.stats().frames >= 40, what="40 frames")
        stats = worker.stats()
        frame = worker.latest()
        assert frame is not None
        assert stats.state is WorkerState.RUNNING and stats.last_error == "" and stats.reconnects == 0
        assert 30 <= stats.fps <= 75, stats.fps  # configured 60 fps (a loaded CI host delivers fewer)
        assert stats.input_size_px == (320, 240) and stats.output_size_px == (128, 128)
        assert frame.pixels.shape == (128, 128, 3) and not frame.pixels.flags.writeable
        assert frame.jpeg is not None and frame.jpeg[:2] == b"\xff\xd8" and frame.jpeg[-2:] == b"\xff\xd9"
        assert decode_jpeg(frame.jpeg).shape == (128, 128, 3)
        assert 0 < frame.processing_ns < 500_000_000
        assert abs(time.time_ns() - frame.capture_ns) < 1e9
        assert stats.drops >= stats.frames - 2, "nobody publishes: every replaced frame is a drop"
    finally:
        assert worker.stop(1.0)
    assert worker.stats().state is WorkerState.STOPPED


class Gated(Scripted):
    """Delivers one 8x8 frame per :meth:`allow`."""

    def __init__(self) -> None:
        super().__init__([])
        self.permits = threading.Semaphore(0)

    def allow(self) -> None:
        self.permits.release()

    def read(self, timeout_s: float) -> RawFrame:
        if not self.permits.acquire(timeout=timeout_s):
            raise SourceError("gate closed")
        self.sequence += 1
        return RawFrame(np.zeros((8, 8, 3), np.uint8), time.time_ns(), ChannelOrder.RGB, self.sequence)


def test_drops_count_only_frames_never_published() -> None:
    source = Gated()
    worker = CaptureWorker(camera(source={"type": "zenoh", "camera": "x"}), source=source)
    worker.start()

    def deliver(count: int) -> None:
        source.allow()
        wait_until(lambda: worker.stats().frames == count, what=f"frame {count}")

    try:
        deliver(1)
        assert worker.stats().drops == 0
        first = worker.latest()
        assert first is not None
        worker.mark_published(first.sequence)
        deliver(2)
        assert worker.stats().drops == 0, "the replaced frame was published"
        deliver(3)
        assert worker.stats().drops == 1, "frame 2 was replaced unpublished"
        worker.mark_published(first.sequence)  # an old sequence changes nothing
        deliver(4)
        assert worker.stats().drops == 2
    finally:
        worker.stop(1.0)


@pytest.mark.timeout(20)
def test_source_failing_mid_stream_recovers_with_backoff() -> None:
    config = camera(
        source={"type": "synthetic", "width_px": 160, "height_px": 120, "fps": 100, "fail_after_frames": 10}
    )
    worker = CaptureWorker(config, backoff=FAST)
    worker.start()
    try:
        wait_until(
            lambda: worker.stats().reconnects >= 1 and worker.state is WorkerState.RUNNING, what="recovery"
        )
        after = worker.stats()
        assert "simulated failure after 10 frames" in after.last_error
        assert after.errors >= 1
        wait_until(lambda: worker.stats().frames >= after.frames + 10, what="frames after the recovery")
        frame = worker.latest()
        assert frame is not None and frame.source_sequence >= 15
    finally:
        assert worker.stop(1.0)


def test_unexpected_exceptions_and_failing_opens_are_retried(caplog: pytest.LogCaptureFixture) -> None:
    source = Scripted([(32, 24), KeyError("driver bug"), (32, 24), SourceError("unplugged")])
    worker = CaptureWorker(camera(source={"type": "zenoh", "camera": "x"}), source=source, backoff=FAST)
    worker.start()
    try:
        wait_until(
            lambda: worker.stats().reconnects >= 2 and worker.stats().frames >= 5, what="two recoveries"
        )
        assert worker.state is WorkerState.RUNNING
        assert worker.last_error == "unplugged"
        assert source.opens == 3 and source.closes >= 2
        assert "camera capture failed unexpectedly" in caplog.text and "KeyError" in caplog.text
    finally:
        worker.stop(1.0)


def test_impossible_crop_known_only_from_frames_fails_the_camera_not_the_caller() -> None:
    config = camera(
        source={"type": "zenoh", "camera": "x"}, pipeline={"crop": {"rows": [0, 100], "cols": [0, 100]}}
    )
    source = Scripted([], then=(64, 48))
    worker = CaptureWorker(config, source=source)
    worker.start()
    wait_until(lambda: worker.state is WorkerState.FAILED, what="failed state")
    assert worker.join(1.0), "a failed worker's thread ends"
    stats = worker.stats()
    assert "camera 'cam': pipeline impossible for the 64x48 px frames" in stats.last_error
    assert "crop rows 0:100 outside" in stats.last_error
    assert worker.latest() is None and stats.reconnects == 0 and source.closes == 1


def test_frame_size_change_rebuilds_the_pipeline() -> None:
    source = Scripted([(64, 48)] * 3, then=(32, 24))
    worker = CaptureWorker(camera(source={"type": "zenoh", "camera": "x"}, pipeline={"resize_px": [16, 16]}),
                           source=source)  # fmt: skip
    worker.start()
    try:
        wait_until(lambda: (worker.stats().input_size_px or (0, 0)) == (32, 24), what="the new size")
        assert worker.stats().output_size_px == (16, 16) and worker.state is WorkerState.RUNNING
    finally:
        worker.stop(1.0)


def test_a_source_that_cannot_be_built_marks_the_worker_failed() -> None:
    worker = CaptureWorker(camera(source={"type": "zenoh", "camera": "top"}), context=SourceContext(bus=None))
    assert worker.state is WorkerState.FAILED and worker.source is None
    assert "needs the bus (SourceContext.bus is None)" in worker.last_error
    worker.start()  # nothing to run
    assert worker.join(0.1)


def test_stop_is_prompt_even_mid_read() -> None:
    worker = CaptureWorker(camera(source={"type": "synthetic", "width_px": 64, "height_px": 48, "fps": 2}))
    worker.start()
    wait_until(lambda: worker.stats().frames >= 1)
    start = time.monotonic()
    assert worker.stop(1.5)
    assert time.monotonic() - start < 1.0


# -- the zenoh source ----------------------------------------------------------------------------------------


@pytest.fixture
async def buses(endpoint: str, cell: str) -> AsyncIterator[tuple[Bus, Bus]]:
    """(device side, camera side): two sessions of one cell linked over TCP loopback."""
    device = Bus(listener(endpoint), cell=cell, service="device")
    cam = Bus(connector(endpoint), cell=cell, service="camera")
    await device.open()
    await cam.open()
    yield device, cam
    await cam.close()
    await device.close()


def device_frame(pub: Any, stamp_ns: int, pixels: np.ndarray[Any, Any], jpeg: bool = False) -> CameraFrame:
    height, width = pixels.shape[:2]
    header = pub.header(stamp_ns=stamp_ns, frame_id="top")
    if jpeg:
        return CameraFrame(header=header, camera="top", width_px=width, height_px=height,
                           pixel_format=PixelFormat.JPEG, jpeg=encode_jpeg(pixels, 95))  # fmt: skip
    return CameraFrame(header=header, camera="top", width_px=width, height_px=height,
                       pixel_format=PixelFormat.RGB8, pixels=pixels)  # fmt: skip


@pytest.mark.integration
@pytest.mark.timeout(30)
async def test_zenoh_source_delivers_device_frames_latest_wins(buses: tuple[Bus, Bus]) -> None:
    device, cam = buses
    config = parse_source_config({"type": "zenoh", "camera": "top"})
    source = make_source(config, SourceContext(bus=cam))
    assert isinstance(source, ZenohSource) and source.nominal_size is None
    other = make_source(parse_source_config({"type": "zenoh", "camera": "side"}), SourceContext(bus=cam))
    source.open()
    other.open()
    pub = device.publisher(topic("camera.device"), camera="top")
    rng = np.random.default_rng(3)
    first = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    deadline = time.monotonic() + 10
    got: RawFrame | None = None
    while got is None and time.monotonic() < deadline:  # Zenoh routes a new subscriber asynchronously
        pub.put(device_frame(pub, 1_700_000_000_123_456_789, first))
        try:
            got = await asyncio.to_thread(source.read, 0.2)
        except SourceError:
            continue
    assert got is not None, "no device frame arrived"
    assert got.capture_ns == 1_700_000_000_123_456_789, "capture time is the device's stamp"
    assert got.order is ChannelOrder.RGB and got.pixels.shape == (48, 64, 3)
    np.testing.assert_array_equal(got.pixels, first)
    assert source.nominal_size == (64, 48)

    # latest wins: three frames while nobody reads, one read gets the newest
    frames = [rng.integers(0, 256, (48, 64, 3), dtype=np.uint8) for _ in range(3)]
    for i, pixels in enumerate(frames):
        pub.put(device_frame(pub, 1_700_000_001_000_000_000 + i, pixels))
    await asyncio.sleep(0.3)
    newest = await asyncio.to_thread(source.read, 1.0)
    assert newest.capture_ns == 1_700_000_001_000_000_002
    np.testing.assert_array_equal(newest.pixels, frames[-1])
    assert source.overwritten >= 2

    # JPEG device frames are decoded
    smooth = np.zeros((48, 64, 3), np.uint8)
    smooth[..., 0] = 200
    pub.put(device_frame(pub, 1_700_000_002_000_000_000, smooth, jpeg=True))
    decoded = await asyncio.to_thread(source.read, 2.0)
    assert decoded.capture_ns == 1_700_000_002_000_000_000
    assert np.abs(decoded.pixels.astype(int) - smooth).max() <= 3

    # another camera's stream is not mixed in; a quiet stream times out
    with pytest.raises(SourceError, match=r"no frame on .*/camera/device/side within 0.1 s"):
        await asyncio.to_thread(other.read, 0.1)

    # closed: nothing is delivered, a blocked read is woken
    blocked = asyncio.create_task(asyncio.to_thread(source.read, 5.0))
    await asyncio.sleep(0.1)
    start = time.monotonic()
    source.close()
    with pytest.raises(SourceError, match="is not open"):
        await blocked
    assert time.monotonic() - start < 0.5
    pub.put(device_frame(pub, 1_700_000_003_000_000_000, first))
    await asyncio.sleep(0.2)
    source.open()  # re-armed: an old frame never comes back
    with pytest.raises(SourceError, match="within"):
        await asyncio.to_thread(source.read, 0.1)


def test_zenoh_source_without_a_bus_is_a_clear_error() -> None:
    config = parse_source_config({"type": "zenoh", "camera": "top"})
    with pytest.raises(SourceError, match="needs the bus"):
        make_source(config)
    with pytest.raises(ValueError, match="String should match pattern"):
        parse_source_config({"type": "zenoh", "camera": "a/b"})


@pytest.mark.integration
@pytest.mark.timeout(30)
async def test_worker_on_a_zenoh_stream_stops_promptly(buses: tuple[Bus, Bus]) -> None:
    _, cam = buses
    worker = CaptureWorker(camera(source={"type": "zenoh", "camera": "top"}), context=SourceContext(bus=cam),
                           read_timeout_s=5.0)  # fmt: skip
    worker.start()
    await asyncio.sleep(0.2)
    start = time.monotonic()
    assert await asyncio.to_thread(worker.stop, 1.0)
    assert time.monotonic() - start < 0.5, "the zenoh source's wait is cut short"
    assert threading.active_count() >= 1
