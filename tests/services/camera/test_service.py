"""The camera service: in this process on the in-memory network (device streams in, frame sets out, staleness,
HTTP), and as a process (`python -m vlacell.tools.cli camera`): a video file and synthetic cameras end to end into a
subscriber here, recovery shown on /cameras, browser-style snapshot and MJPEG stream, SIGTERM with a stream
open."""

from __future__ import annotations

import asyncio
import signal
import threading
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np
import pytest
import yaml

from tests.conftest import Processes, listener, wait_http
from tests.harness.inproc import in_process
from tests.harness.paths import CAMERA_EXAMPLES
from vlacell.camera.api import make_router, redact
from vlacell.camera.config import CameraConfig, parse_cameras
from vlacell.camera.service import CameraService
from vlacell.camera.settings import CameraSettings
from vlacell.contracts.jpeg import decode_jpeg
from vlacell.contracts.messages import CameraFrame, FrameSet, PixelFormat
from vlacell.contracts.topics import topic
from vlacell.core.bus import Bus, Subscription
from vlacell.tools.buscheck import free_tcp_port

pytestmark = [pytest.mark.timeout(120)]

TWIN = CAMERA_EXAMPLES / "twin.yaml"


@asynccontextmanager
async def camera(
    cell: str, configs: list[CameraConfig] | None = None, **settings: Any
) -> AsyncIterator[tuple[CameraService, httpx.AsyncClient, Bus]]:
    """The service in this process on the in-memory network; ``configs`` bypasses the settings' cameras. Yields
    the service, its HTTP client and the test's bus (standing in for the twin's devices)."""
    config = CameraSettings(cell=cell, http_port=0, **settings)
    service = CameraService(config, configs)
    async with in_process(service, config, make_router(service), tester="robot") as inproc:
        yield service, inproc.client, inproc.bus


async def next_set(sub: Subscription[FrameSet], timeout_s: float = 5.0) -> FrameSet:
    while sub.get_nowait() is not None:
        pass
    return (await asyncio.wait_for(sub.get(), timeout_s)).message


class TwinDevices:
    """Publishes `camera/device/{top,side,wrist}` like the twin (RGB, 30 Hz, wall-clock stamps)."""

    def __init__(self, bus: Bus) -> None:
        self.pubs = {
            name: bus.publisher(topic("camera.device"), camera=name) for name in ("top", "side", "wrist")
        }
        self.paused: set[str] = set()
        self.sent: dict[str, dict[int, np.ndarray[Any, Any]]] = {name: {} for name in self.pubs}
        self.rng = np.random.default_rng(7)

    async def run(self) -> None:
        while True:
            for name, pub in self.pubs.items():
                if name in self.paused:
                    continue
                stamp = time.time_ns()
                pixels = self.rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
                self.sent[name][stamp] = pixels
                pub.put(CameraFrame(header=pub.header(stamp_ns=stamp, frame_id=name), camera=name, width_px=64,
                                    height_px=48, pixel_format=PixelFormat.RGB8, pixels=pixels))  # fmt: skip
            await asyncio.sleep(1 / 30)


async def test_twin_device_streams_become_frame_sets_and_a_stalled_one_is_flagged(cell: str) -> None:
    async with camera(cell, config_file=TWIN) as (_, client, device_bus):
        devices = TwinDevices(device_bus)
        task = asyncio.create_task(devices.run())
        try:
            sets = device_bus.subscribe(topic("camera.frames"))
            deadline = time.monotonic() + 15
            while True:
                fs = await next_set(sets)
                if fs.complete or time.monotonic() > deadline:
                    break
            assert fs.complete and fs.missing == {}, fs.missing
            assert [f.camera for f in fs.frames] == ["top", "side", "wrist"]
            for f in fs.frames:
                assert f.header.stamp_ns in devices.sent[f.camera], (
                    "header.stamp_ns is the device's capture time"
                )
                assert f.pixel_format is PixelFormat.RGB8 and f.header.source == "camera"
                np.testing.assert_array_equal(f.pixels, devices.sent[f.camera][f.header.stamp_ns])
                assert f.header.stamp_ns <= fs.header.stamp_ns
            assert (
                max(f.header.stamp_ns for f in fs.frames) - min(f.header.stamp_ns for f in fs.frames) < 100e6
            )
            assert (await client.get("/readyz")).status_code == 200

            devices.paused.add("wrist")
            stalled = time.monotonic()
            while True:
                fs = await next_set(sets)
                if "wrist" in fs.missing:
                    break
                assert time.monotonic() - stalled < 2.0, "the stalled stream was not flagged"
            assert time.monotonic() - stalled < 0.2 + 0.3, "flagged within the bound (+ transport and a tick)"
            assert not fs.complete and fs.missing["wrist"].startswith("stale: last frame ")
            assert [f.camera for f in fs.frames] == ["top", "side"]
            ready = await client.get("/readyz")
            assert ready.status_code == 503
            check = next(c for c in ready.json()["checks"] if c["name"] == "camera wrist")
            assert not check["ok"] and check["detail"].startswith("stale: last frame")
            status = (await client.get("/cameras")).json()["cameras"]["wrist"]
            assert status["left_out"].startswith("stale") and status["last_frame_age_ms"] > 200

            devices.paused.clear()
            deadline = time.monotonic() + 5
            while not (fs := await next_set(sets)).complete:
                assert time.monotonic() < deadline, "never complete again"
            metrics = (await client.get("/metrics")).text
            for name in ("vlacell_camera_fps", "vlacell_camera_drops_total", "vlacell_camera_reconnects_total",
                         "vlacell_camera_frame_age_seconds", "vlacell_camera_sets_total"):  # fmt: skip
                assert f'{name}{{service="camera",cell="{cell}"' in metrics, name
            # the chain's first stage, per camera, every frame published
            for cam in ("top", "side", "wrist"):
                prefix = f'vlacell_camera_capture_to_set_ms_count{{service="camera",cell="{cell}",camera="{cam}"}} '
                count = next(ln for ln in metrics.splitlines() if ln.startswith(prefix))
                assert int(count.removeprefix(prefix)) >= 1, count
        finally:
            task.cancel()


class Trios:
    """Sends one frame per camera on demand, and finds the frame set that holds exactly what it sent."""

    def __init__(self, bus: Bus) -> None:
        self.pubs = TwinDevices(bus).pubs
        self.sets = bus.subscribe(topic("camera.frames"))

    def send(self, names: tuple[str, ...] = ("top", "side", "wrist")) -> dict[str, int]:
        sent = {}
        for name in names:
            pub, stamp = self.pubs[name], time.time_ns()
            pub.put(CameraFrame(header=pub.header(stamp_ns=stamp, frame_id=name), camera=name, width_px=64,
                                height_px=48, pixel_format=PixelFormat.RGB8,
                                pixels=np.zeros((48, 64, 3), np.uint8)))  # fmt: skip
            sent[name] = stamp
        return sent

    async def holding(self, sent: dict[str, int], timeout_s: float = 5.0) -> tuple[FrameSet, float]:
        """The first set with exactly ``sent``'s frames, and the host seconds until it came (sets with older
        frames go by)."""
        start = time.monotonic()
        while True:
            fs = (await asyncio.wait_for(self.sets.get(), timeout_s)).message
            if {f.camera: f.header.stamp_ns for f in fs.frames} == sent:
                return fs, time.monotonic() - start
            if time.monotonic() - start > timeout_s:
                raise TimeoutError(f"no set with {sent}; the last held {[f.header for f in fs.frames]}")

    async def warm_up(self) -> FrameSet:
        """Trios until one comes back in a set (the capture threads subscribe after the service starts)."""
        for _ in range(100):
            try:
                fs, _ = await self.holding(self.send(), timeout_s=0.3)
                return fs
            except TimeoutError:
                continue
        raise AssertionError("no trio ever came back in a frame set")


def slow_twin_cameras() -> list[CameraConfig]:
    """The twin's cameras with a 1.5 s staleness bound: a 2 Hz test output keeps its frames in the sets."""
    cameras = yaml.safe_load(TWIN.read_text())["cameras"]
    return parse_cameras([{**c, "stale_after_ms": 1500} for c in cameras], origin="test")


async def test_arrival_timing_sends_each_new_trio_at_once_and_falls_back_without_one(cell: str) -> None:
    """Arrival timing (the default) at 2 Hz: a set goes out when the third camera's frame is in, not on a
    500 ms tick; with one camera silent, the next set waits for the fallback (1.5 periods = 750 ms after the
    last), complete or not (here with the wrist's older frame, still within its bound)."""
    async with camera(cell, slow_twin_cameras(), config_file=TWIN, output_rate_hz=2.0) as (
        service,
        _,
        device_bus,
    ):
        assert service.settings.frame_set_timing == "arrival"
        trios = Trios(device_bus)
        await trios.warm_up()
        took = []
        for _ in range(3):
            await asyncio.sleep(0.4)  # past the 0.75-period minimum gap (375 ms)
            fs, took_s = await trios.holding(trios.send())
            assert fs.complete
            took.append(took_s)
        assert max(took) < 0.25, f"sent when the last frame is in, not on a 500 ms tick: {took}"
        last_stamp, wrist = fs.header.stamp_ns, fs.frames[2].header.stamp_ns
        sent = trios.send(("top", "side"))  # the wrist stays silent
        fs, _ = await trios.holding(sent | {"wrist": wrist})
        gap_s = (fs.header.stamp_ns - last_stamp) / 1e9
        assert gap_s >= 0.75 - 0.002, f"a set {gap_s:.3f} s after the last, before the fallback"


async def test_tick_timing_holds_a_trio_until_its_tick(cell: str) -> None:
    """The positive control of the test above: under tick timing at 2 Hz, a trio sent just after a tick
    waits for the next one (about 450 ms)."""
    async with camera(
        cell, slow_twin_cameras(), config_file=TWIN, output_rate_hz=2.0, frame_set_timing="tick"
    ) as (_, _, bus):
        trios = Trios(bus)
        await trios.warm_up()  # a tick has just gone out
        await asyncio.sleep(0.05)
        _, took_s = await trios.holding(trios.send())
        assert took_s > 0.3, f"under tick timing the trio came after {took_s:.3f} s"


async def test_http_errors_optional_and_failed_cameras(cell: str) -> None:
    cameras = parse_cameras([
        {"name": "synth", "source": {"type": "synthetic", "width_px": 160, "height_px": 120, "fps": 30}},
        {"name": "quiet", "source": {"type": "zenoh", "camera": "nobody"}, "required": False},
    ])  # fmt: skip
    # a crop the 160x120 frames cannot hold, built without the load-time check: found on the first frame
    bad_crop = {"crop": {"rows": [0, 500], "cols": [0, 10]}}
    source = {"type": "synthetic", "width_px": 160, "height_px": 120}
    cameras.append(
        CameraConfig.model_validate(
            {"name": "bad", "required": False, "pipeline": bad_crop, "source": source}
        )
    )
    settings = {"cameras": [{"name": "unused", "source": {"type": "synthetic"}}], "output_rate_hz": 50}
    async with camera(cell, cameras, **settings) as (service, client, _):
        assert (await client.get("/cameras/nope/snapshot.jpg")).status_code == 404
        assert (await client.get("/cameras/nope")).status_code == 404
        no_frame = await client.get("/cameras/quiet/snapshot.jpg")
        assert no_frame.status_code == 503 and "has no frame yet" in no_frame.json()["detail"]
        deadline = time.monotonic() + 10
        while (await client.get("/readyz")).status_code != 200:
            assert time.monotonic() < deadline, (await client.get("/readyz")).json()
            await asyncio.sleep(0.05)
        checks = {c["name"]: c for c in (await client.get("/readyz")).json()["checks"]}
        assert (
            checks["camera quiet"]["ok"]
            and checks["camera quiet"]["detail"] == "optional, left out: no frame yet"
        )
        assert (
            checks["camera bad"]["ok"]
            and "optional, left out: failed: camera 'bad'" in checks["camera bad"]["detail"]
        )
        fs = service.publish_once()
        assert fs.complete and fs.missing == {} and [f.camera for f in fs.frames] == ["synth"]
        status = (await client.get("/cameras")).json()
        assert status["output_rate_hz"] == 50 and status["sets_published"] > 0
        assert status["cameras"]["quiet"]["left_out"] == "no frame yet"
        assert status["cameras"]["quiet"]["resolution_in"] is None
        bad = status["cameras"]["bad"]
        assert bad["state"] == "failed" and "crop rows 0:500 outside" in bad["last_error"]
        assert bad["left_out"].startswith("failed: ") and bad["reconnects"] == 0
        stream = await client.get("/cameras/bad/stream")
        assert stream.status_code == 503 and "failed" in stream.json()["detail"]
        synth = status["cameras"]["synth"]
        assert synth["resolution_in"] == [160, 120] and synth["resolution_out"] == [160, 120]
        assert synth["state"] == "running" and synth["encoding"] == "raw" and synth["source"] == "synthetic"
        snap = await client.get("/cameras/synth/snapshot.jpg")
        assert snap.status_code == 200 and snap.headers["content-type"] == "image/jpeg"
        assert decode_jpeg(snap.content).shape == (120, 160, 3)
        started = service.sets_published
        await asyncio.sleep(1.0)
        assert 40 <= service.sets_published - started <= 55, "about 50 sets per second"


def test_credentials_in_urls_are_masked() -> None:
    assert redact("cannot open camera 'rtsp://admin:s3cret@10.0.0.5:554/stream'") == (
        "cannot open camera 'rtsp://***@10.0.0.5:554/stream'"
    )
    assert redact({"device": "http://u:p@cam/x.mjpg", "fps": 30, "list": ["rtsp://a@b"]}) == {
        "device": "http://***@cam/x.mjpg", "fps": 30, "list": ["rtsp://***@b"]}  # fmt: skip
    assert redact("/dev/video0") == "/dev/video0"


# -- the service as a process ----------------------------------------------------------------------------------


def write_video(path: Path, frames: int = 30, size: tuple[int, int] = (160, 120)) -> None:
    """An MJPG .avi at 30 fps: solid blue in BGR (so RGB output must be blue), a moving white bar."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 30.0, size)
    assert writer.isOpened()
    for i in range(frames):
        image = np.zeros((size[1], size[0], 3), np.uint8)
        image[..., 0] = 255  # BGR: blue
        image[:, (i * 4) % size[0] : (i * 4) % size[0] + 8] = 255
        writer.write(image)
    writer.release()


def parse_parts(buffer: bytearray) -> list[tuple[dict[str, str], bytes]]:
    """Complete multipart parts at the start of ``buffer`` (consumed from it)."""
    parts: list[tuple[dict[str, str], bytes]] = []
    while True:
        start = buffer.find(b"--frame\r\n")
        head_end = buffer.find(b"\r\n\r\n", start)
        if start < 0 or head_end < 0:
            return parts
        lines = buffer[start + len(b"--frame\r\n") : head_end].decode("ascii").split("\r\n")
        headers = {k.lower(): v.strip() for k, v in (line.split(":", 1) for line in lines)}
        length = int(headers["content-length"])
        body_start = head_end + 4
        if len(buffer) < body_start + length + 2:
            return parts
        parts.append((headers, bytes(buffer[body_start : body_start + length])))
        assert buffer[body_start + length : body_start + length + 2] == b"\r\n"
        del buffer[: body_start + length + 2]


def read_stream(
    url: str, parts_wanted: int, timeout_s: float = 10.0
) -> tuple[httpx.Response, list[Any], float]:
    parts: list[tuple[dict[str, str], bytes]] = []
    buffer = bytearray()
    with httpx.stream("GET", url, timeout=timeout_s) as response:
        start = time.monotonic()
        for chunk in response.iter_bytes():
            buffer += chunk
            parts += parse_parts(buffer)
            if len(parts) >= parts_wanted:
                break
        return response, parts, time.monotonic() - start


@pytest.fixture
async def camera_process(
    endpoint: str, cell: str, processes: Processes, tmp_path: Path
) -> AsyncIterator[Any]:
    video = tmp_path / "clip.avi"
    write_video(video)
    cameras = [
        {"name": "video", "source": {"type": "opencv", "device": str(video), "loop": True},
         "pipeline": {"rotation": "cw90", "resize_px": [96, 128]}, "encoding": "jpeg"},
        {"name": "synth", "source": {"type": "synthetic", "width_px": 320, "height_px": 240, "fps": 30},
         "encoding": "raw"},
        {"name": "flaky", "source": {"type": "synthetic", "width_px": 160, "height_px": 120, "fps": 30,
                                     "fail_after_frames": 15}, "encoding": "jpeg", "required": False},
    ]  # fmt: skip
    config = tmp_path / "cameras.yaml"
    config.write_text(yaml.safe_dump({"cameras": cameras}))
    bus = Bus(listener(endpoint), cell=cell, service="tester")
    await bus.open()
    port = free_tcp_port()
    proc, log = processes.start(
        "-m", "vlacell.tools.cli", "camera", "--config-file", str(config), "--cell", cell, "--bus.connect", endpoint,
        "--no-bus.multicast-scouting", "--http-port", str(port), "--reconnect-initial-s", "0.1", name="camera",
    )  # fmt: skip
    url = f"http://127.0.0.1:{port}"
    await asyncio.to_thread(wait_http, f"{url}/readyz", proc=proc, log=log, timeout_s=60)
    await bus.wait_for_service("camera", timeout_s=10)
    yield bus, url, proc, log
    await bus.close()


@pytest.mark.slow
@pytest.mark.integration
async def test_video_and_synthetic_cameras_end_to_end_through_zenoh(camera_process: Any) -> None:
    bus, url, proc, _ = camera_process
    sets = bus.subscribe(topic("camera.frames"), depth=64)
    received: list[FrameSet] = []
    start = time.monotonic()
    while time.monotonic() - start < 2.0:
        received.append((await asyncio.wait_for(sets.get(), 5)).message)
    rate = len(received) / (time.monotonic() - start)
    assert 24 <= rate <= 36, f"{rate:.1f} sets/s at output_rate_hz 30"
    seqs = [fs.header.seq for fs in received]
    assert seqs == sorted(seqs)
    for fs in received:
        assert fs.complete, fs.missing  # flaky is optional: its reconnect never makes a set incomplete
        assert fs.header.source == "camera"
        by_name = {f.camera: f for f in fs.frames}
        assert {"video", "synth"} <= set(by_name)
        for f in fs.frames:
            assert f.header.stamp_ns <= fs.header.stamp_ns
            assert fs.header.stamp_ns - f.header.stamp_ns < 200e6
        video = by_name["video"]
        assert video.pixel_format is PixelFormat.JPEG and video.jpeg is not None
        assert (video.width_px, video.height_px) == (96, 128)
        synth = by_name["synth"]
        assert synth.pixel_format is PixelFormat.RGB8 and synth.pixels is not None
        assert synth.pixels.shape == (240, 320, 3)
    rgb = decode_jpeg(received[-1].frames[0].jpeg or b"")
    assert rgb.shape == (128, 96, 3)
    mean = rgb.reshape(-1, 3).mean(axis=0)
    assert mean[2] > 200 and mean[0] < 120, f"BGR blue must arrive as RGB blue, mean {mean}"

    async with httpx.AsyncClient(base_url=url, timeout=10) as client:
        deadline = time.monotonic() + 10
        while True:
            flaky = (await client.get("/cameras")).json()["cameras"]["flaky"]
            if flaky["reconnects"] >= 1 and flaky["state"] == "running":
                break
            assert time.monotonic() < deadline, flaky
            await asyncio.sleep(0.1)
        assert "simulated failure after 15 frames" in flaky["last_error"]
        body = (await client.get("/cameras")).json()["cameras"]
        video_status = body["video"]
        assert video_status["source"] == "opencv" and video_status["state"] == "running"
        assert video_status["resolution_in"] == [160, 120] and video_status["resolution_out"] == [96, 128]
        assert 20 <= video_status["fps"] <= 40 and video_status["reconnects"] == 0
        assert 0 <= video_status["last_frame_age_ms"] < 200
        for name, shape in (("video", (128, 96, 3)), ("synth", (240, 320, 3))):
            snap = await client.get(f"/cameras/{name}/snapshot.jpg")
            assert snap.status_code == 200 and snap.headers["content-type"] == "image/jpeg"
            assert snap.content[:2] == b"\xff\xd8" and snap.content[-2:] == b"\xff\xd9"
            image = cv2.imdecode(np.frombuffer(snap.content, np.uint8), cv2.IMREAD_COLOR)
            assert image is not None and image.shape == shape
        assert (await client.get("/cameras/nope/stream")).status_code == 404

    response, parts, _ = await asyncio.to_thread(read_stream, f"{url}/cameras/synth/stream", 6)
    assert response.status_code == 200
    assert response.headers["content-type"] == "multipart/x-mixed-replace; boundary=frame"
    seen = set()
    for headers, data in parts:
        assert headers["content-type"] == "image/jpeg"
        assert data[:2] == b"\xff\xd8" and data[-2:] == b"\xff\xd9"
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        assert image is not None and image.shape == (240, 320, 3)
        seen.add(data)
    assert len(seen) == len(parts), "every part is a new frame"
    _, parts, elapsed = await asyncio.to_thread(read_stream, f"{url}/cameras/video/stream?fps=10", 6)
    assert len(parts) == 6 and elapsed >= 0.4, f"6 parts at <= 10 fps took only {elapsed:.2f} s"
    assert proc.poll() is None


@pytest.mark.slow
@pytest.mark.integration
async def test_sigterm_with_a_stream_open_stops_within_the_budget(camera_process: Any) -> None:
    _, url, proc, log = camera_process
    got_parts = threading.Event()
    ended = threading.Event()
    errors: list[BaseException] = []

    def watch() -> None:
        buffer = bytearray()
        try:
            with httpx.stream("GET", f"{url}/cameras/synth/stream", timeout=10) as response:
                for chunk in response.iter_bytes():
                    buffer += chunk
                    if parse_parts(buffer):
                        got_parts.set()
        except httpx.HTTPError as exc:
            errors.append(exc)
        ended.set()

    reader = threading.Thread(target=watch, daemon=True)
    reader.start()
    assert await asyncio.to_thread(got_parts.wait, 10)
    start = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    rc = await asyncio.to_thread(proc.wait, 10)
    took = time.monotonic() - start
    assert rc == 0, log.read_text()
    # uvicorn waits up to 1 s for open responses before the lifespan stops the service: a stream that held
    # the shutdown would take longer than that on its own
    assert took < 1.0, f"stopping took {took:.2f} s with a stream open"
    assert await asyncio.to_thread(ended.wait, 5), "the stream did not end"
    text = log.read_text()
    assert "timeout graceful shutdown exceeded" not in text, text
    assert "service stopped" in text
