"""HTTP control plane of the camera service (thin: it reads the capture workers' latest frames and stats).

- ``GET /cameras``: every camera: source, resolution in and out, measured fps, last frame age, frames,
  drops, reconnects, state, last error, and whether / why it is left out of the frame set.
- ``GET /cameras/{name}``: the same for one camera (404 for an unknown one).
- ``GET /cameras/{name}/snapshot.jpg``: the latest processed frame as ``image/jpeg`` (404 unknown camera,
  503 no frame yet). A ``raw`` camera's frame is encoded on demand (off the event loop, once per frame).
- ``GET /cameras/{name}/stream``: MJPEG (``multipart/x-mixed-replace; boundary=frame``), what a browser shows
  in an ``<img>``: each part ``Content-Type: image/jpeg`` + ``Content-Length``. A part per new processed
  frame, at most ``?fps=`` (and ``stream_max_fps``) per second; a slow client skips frames, never queues
  them (503 for a failed camera). The stream ends when the client disconnects, on SIGTERM / SIGINT, or
  when the service stops.

URL credentials in source configs and errors (``rtsp://user:pass@host``) are masked in every answer.

Ending streams on the signal matters: uvicorn's graceful shutdown waits for open responses *before* the
lifespan stops the service, so a stream that only watched the service would hold the shutdown for uvicorn's
whole grace period; :class:`~vlacell.core.shutdown.ShutdownWatch` tells the streams.
"""

from __future__ import annotations

import asyncio
import contextlib
import re
from collections.abc import AsyncIterator
from typing import Any

from fastapi import APIRouter, HTTPException, Query
from fastapi.responses import Response, StreamingResponse

from vlacell.camera.capture import CaptureWorker, WorkerState
from vlacell.camera.config import CameraConfigError
from vlacell.camera.service import CameraService
from vlacell.camera.sync import ProcessedFrame, frame_age_ns
from vlacell.contracts.jpeg import encode_jpeg

BOUNDARY = "frame"
MJPEG_MEDIA_TYPE = f"multipart/x-mixed-replace; boundary={BOUNDARY}"
#: how often a stream looks for a new frame and for shutdown (seconds)
POLL_S = 0.01

_USERINFO = re.compile(r"(?<=://)[^/@\s]+@")


def redact(value: Any) -> Any:
    """``value`` with the credentials of any URL in it (``rtsp://user:pass@host``) masked, recursively."""
    if isinstance(value, str):
        return _USERINFO.sub("***@", value)
    if isinstance(value, dict):
        return {k: redact(v) for k, v in value.items()}
    if isinstance(value, list):
        return [redact(v) for v in value]
    return value


def camera_status(service: CameraService, name: str) -> dict[str, Any]:
    """One camera's status for ``GET /cameras`` (sizes as ``[width, height]``, ages in ms)."""
    worker = service.workers[name]
    config = worker.config
    stats = worker.stats()
    frame = worker.latest()
    age_ms = None
    if frame is not None and service.runtime is not None:
        clock = service.runtime.clock
        age_ms = round(frame_age_ns(frame, clock.now_ns(), clock.monotonic_ns()) / 1e6, 1)
    size_in = stats.input_size_px or config.declared_size_px()
    size_out = stats.output_size_px
    if size_out is None and size_in is not None and stats.state is not WorkerState.FAILED:
        with contextlib.suppress(CameraConfigError):  # the worker reports it once frames arrive
            size_out = config.build_pipeline(size_in).output_size_px
    assembly = service.last_assembly
    return {
        "name": name,
        "source": config.source.type,
        "source_config": redact(config.source.model_dump(mode="json")),
        "required": config.required,
        "encoding": config.encoding.value,
        "resolution_in": list(size_in) if size_in else None,
        "resolution_out": list(size_out) if size_out else None,
        "fps": round(stats.fps, 2),
        "last_frame_age_ms": age_ms,
        "stale_after_ms": config.stale_after_ms,
        "frames": stats.frames,
        "drops": stats.drops,
        "reconnects": stats.reconnects,
        "errors": stats.errors,
        "state": stats.state.value,
        "last_error": redact(stats.last_error),
        "processing_ms": round(stats.processing_ms, 3),
        "left_out": assembly.all_missing.get(name) if assembly else None,
    }


class JpegCache:
    """The JPEG of each camera's latest frame: the frame's own bitstream (``jpeg`` encoding) or encoded once
    on a worker thread (``raw``). Event loop only."""

    def __init__(self) -> None:
        self._cache: dict[str, tuple[int, bytes]] = {}
        self._locks: dict[str, asyncio.Lock] = {}

    async def jpeg(self, frame: ProcessedFrame, quality: int) -> bytes:
        if frame.jpeg is not None:
            return frame.jpeg
        lock = self._locks.setdefault(frame.camera, asyncio.Lock())
        async with lock:
            cached = self._cache.get(frame.camera)
            if cached is not None and cached[0] == frame.sequence:
                return cached[1]
            data = await asyncio.to_thread(encode_jpeg, frame.pixels, quality)
            self._cache[frame.camera] = (frame.sequence, data)
            return data


def mjpeg_part(jpeg: bytes) -> bytes:
    """One part of the MJPEG stream: boundary line, headers, the JPEG, CRLF."""
    head = f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n\r\n"
    return head.encode("ascii") + jpeg + b"\r\n"


def make_router(service: CameraService) -> APIRouter:
    """Routes bound to ``service``."""
    router = APIRouter(tags=["camera"])
    cache = JpegCache()

    def _worker(name: str) -> CaptureWorker:
        worker = service.workers.get(name)
        if worker is None:
            raise HTTPException(404, f"unknown camera {name!r} (cameras: {', '.join(service.workers)})")
        return worker

    def _latest(worker: CaptureWorker) -> ProcessedFrame:
        frame = worker.latest()
        if frame is None:
            detail = f"camera {worker.name!r} has no frame yet (state {worker.state.value}"
            detail += f", last error: {redact(worker.last_error)})" if worker.last_error else ")"
            raise HTTPException(503, detail)
        return frame

    @router.get("/cameras")
    async def cameras() -> dict[str, Any]:
        """Every camera's status, keyed by name, plus the frame-set counters."""
        return {
            "output_rate_hz": service.settings.output_rate_hz,
            "sets_published": service.sets_published,
            "sets_incomplete": service.sets_incomplete,
            "cameras": {name: camera_status(service, name) for name in service.workers},
        }

    @router.get("/cameras/{name}")
    async def camera(name: str) -> dict[str, Any]:
        _worker(name)
        return camera_status(service, name)

    @router.get("/cameras/{name}/snapshot.jpg", response_class=Response)
    async def snapshot(name: str) -> Response:
        worker = _worker(name)
        frame = _latest(worker)
        data = await cache.jpeg(frame, worker.config.jpeg_quality)
        headers = {"Cache-Control": "no-store", "X-Capture-Stamp-Ns": str(frame.capture_ns)}
        return Response(data, media_type="image/jpeg", headers=headers)

    @router.get("/cameras/{name}/stream", response_class=StreamingResponse)
    async def stream(
        name: str, fps: float | None = Query(default=None, gt=0, le=240, description="frames per second")
    ) -> StreamingResponse:
        worker = _worker(name)
        if worker.state is WorkerState.FAILED:
            raise HTTPException(503, f"camera {name!r} failed: {redact(worker.last_error)}")
        limit = min(fps or service.settings.stream_max_fps, service.settings.stream_max_fps)
        return StreamingResponse(
            _parts(worker, 1.0 / limit),
            media_type=MJPEG_MEDIA_TYPE,
            headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"},
        )

    async def _parts(worker: CaptureWorker, min_interval_s: float) -> AsyncIterator[bytes]:
        loop = asyncio.get_running_loop()
        last_sequence = -1
        next_due = loop.time()
        while not service.shutting_down:
            frame = worker.latest()
            now = loop.time()
            if frame is None or frame.sequence == last_sequence or now < next_due:
                await asyncio.sleep(max(POLL_S, min(next_due - now, 0.1)) if now < next_due else POLL_S)
                continue
            yield mjpeg_part(await cache.jpeg(frame, worker.config.jpeg_quality))
            last_sequence = frame.sequence
            next_due = max(next_due + min_interval_s, now)
        yield f"--{BOUNDARY}--\r\n".encode("ascii")

    return router
