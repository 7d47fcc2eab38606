"""Capture workers: one thread per camera, from the device to the latest processed frame.

A :class:`CaptureWorker` owns one source and runs it on its own daemon thread (capture never runs on the event
loop): open -> read -> pipeline -> JPEG (when the camera's encoding is ``jpeg``) -> store the result as the
camera's latest :class:`~vlacell.camera.sync.ProcessedFrame`, replacing the previous one (latest wins).

- The pipeline is built from the first frame's size (and rebuilt if the size changes), so a recipe that
  cannot work on what the device really delivers (a crop outside the image) fails with a clear error that
  marks *this camera* :attr:`WorkerState.FAILED`; the service keeps running.
- A :class:`~vlacell.camera.sources.base.SourceError` (including a read timeout and
  :class:`~vlacell.camera.sources.base.SourceEnded`) or an unexpected exception from the source or the
  pipeline closes the source, waits (exponential backoff, :class:`Backoff`) and re-opens it; the wait is reset
  by the next frame. Nothing propagates out of the thread.
- States: ``starting`` (until the first frame), ``running``, ``reconnecting`` (from a failure until the next
  frame), ``failed`` (permanent), ``stopped``.

Threading: the capture thread writes; any thread may call :meth:`CaptureWorker.latest`,
:meth:`CaptureWorker.mark_published` and :meth:`CaptureWorker.stats` (one lock guards the slot and the
counters). ``on_frame``, when given, is called on the capture thread after each new frame is stored (outside
the lock; it must not block: the service hands it to the event loop). :meth:`CaptureWorker.stop` returns within
its timeout; a thread blocked in a device read that
ignores timeouts (a live OpenCV device) finishes on its own once the read returns (daemon threads never hold
up the process).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum

from vlacell.camera.config import CameraConfig, CameraConfigError, Encoding
from vlacell.camera.pipeline import Pipeline
from vlacell.camera.sources.base import FrameSource, RawFrame, SourceContext, SourceError, make_source
from vlacell.camera.sources.zenoh import ZenohSource
from vlacell.camera.sync import ProcessedFrame
from vlacell.contracts.jpeg import encode_jpeg

log = logging.getLogger(__name__)


class WorkerState(StrEnum):
    """Where a capture worker is (see the module docstring)."""

    STARTING = "starting"
    RUNNING = "running"
    RECONNECTING = "reconnecting"
    FAILED = "failed"
    STOPPED = "stopped"


@dataclass(frozen=True)
class Backoff:
    """Reconnect delays: ``initial_s`` after the first failure, doubled per further failure, at most
    ``max_s`` (seconds)."""

    initial_s: float = 0.5
    max_s: float = 10.0

    def delay_s(self, failures: int) -> float:
        """The wait after ``failures`` consecutive failures before this one (0 = the first failure)."""
        return float(min(self.initial_s * 2.0 ** min(failures, 60), self.max_s))


@dataclass(frozen=True)
class CaptureStats:
    """A consistent snapshot of one worker.

    ``fps``: frames processed per second over the last ``fps_window_s`` (0 when the camera stalled);
    ``frames``: processed frames; ``drops``: processed frames replaced before any frame set included them;
    ``reconnects``: re-opens of the source after a failure; ``errors``: failures seen; ``processing_ms``:
    moving average of pipeline plus encoding time; sizes are (width, height) of the last frame, None before.
    """

    camera: str
    state: WorkerState
    frames: int
    drops: int
    reconnects: int
    errors: int
    fps: float
    last_error: str
    input_size_px: tuple[int, int] | None
    output_size_px: tuple[int, int] | None
    processing_ms: float


class CaptureWorker:
    """Capture, process and hold the latest frame of one camera (see the module docstring).

    ``source`` may be injected (tests); by default it is built from ``config.source`` with ``context`` (on the
    caller's thread: the event loop, which the ``zenoh`` source needs to subscribe). A source that cannot be
    built marks the worker failed. Times come from ``context.clock``.
    """

    def __init__(
        self,
        config: CameraConfig,
        *,
        context: SourceContext | None = None,
        source: FrameSource | None = None,
        read_timeout_s: float = 1.0,
        backoff: Backoff | None = None,
        fps_window_s: float = 2.0,
        on_frame: Callable[[str], object] | None = None,
    ) -> None:
        self.config = config
        self._on_frame = on_frame
        self.name = config.name
        self.context = context or SourceContext()
        self._clock = self.context.clock
        self._read_timeout_s = read_timeout_s
        self._backoff = backoff or Backoff()
        self._window_ns = round(fps_window_s * 1e9)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._pipeline: Pipeline | None = None
        self._latest: ProcessedFrame | None = None
        self._published = False
        self._arrivals: deque[int] = deque()  # arrival times within the fps window
        self._first_arrival_ns: int | None = None
        self._state = WorkerState.STARTING
        self._frames = self._drops = self._reconnects = self._errors = 0
        self._last_error = ""
        self._processing_ms = 0.0
        self.source: FrameSource | None = source
        if source is None:
            try:
                self.source = make_source(config.source, self.context)
            except (SourceError, ValueError) as exc:
                self._fail(f"cannot create the {config.source.type} source: {exc}")

    # -- life cycle (any thread) ----------------------------------------------------------------------

    def start(self) -> None:
        """Start the capture thread (once; nothing to do for a failed worker)."""
        if self._thread is not None or self.source is None:
            return
        self._thread = threading.Thread(target=self._run, name=f"camera-{self.name}", daemon=True)
        self._thread.start()

    def request_stop(self) -> None:
        """Ask the thread to stop after its current read (a ``zenoh`` source's wait is cut short)."""
        self._stop.set()
        if isinstance(self.source, ZenohSource):
            self.source.close()  # documented as safe from any thread

    def join(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for the thread to end; True when it did (or never started)."""
        if self._thread is not None:
            self._thread.join(timeout_s)
            return not self._thread.is_alive()
        return True

    def stop(self, timeout_s: float = 1.0) -> bool:
        """:meth:`request_stop` then :meth:`join`. Blocking: call it off the event loop."""
        self.request_stop()
        return self.join(timeout_s)

    # -- readers (any thread) -------------------------------------------------------------------------

    @property
    def state(self) -> WorkerState:
        return self._state

    @property
    def last_error(self) -> str:
        return self._last_error

    def cpu_time_s(self) -> float | None:
        """CPU seconds the capture thread has used so far (Linux, while it runs; else None)."""
        thread = self._thread
        if thread is None or thread.ident is None or not thread.is_alive():
            return None
        try:
            return time.clock_gettime(time.pthread_getcpuclockid(thread.ident))
        except (OSError, AttributeError):  # the thread just ended, or not Linux
            return None

    def latest(self) -> ProcessedFrame | None:
        """The newest processed frame (however old), or None before the first."""
        with self._lock:
            return self._latest

    def mark_published(self, sequence: int) -> None:
        """Record that frame ``sequence`` went into a frame set (it no longer counts as a drop)."""
        with self._lock:
            if self._latest is not None and self._latest.sequence == sequence:
                self._published = True

    def stats(self, now_monotonic_ns: int | None = None) -> CaptureStats:
        """A snapshot of the counters; ``fps`` is measured up to ``now_monotonic_ns`` (default: now)."""
        now = self._clock.monotonic_ns() if now_monotonic_ns is None else now_monotonic_ns
        with self._lock:
            latest = self._latest
            fps = 0.0
            if self._first_arrival_ns is not None:
                window = min(self._window_ns, now - self._first_arrival_ns)
                recent = sum(1 for t in self._arrivals if now - t <= self._window_ns)
                if window > 0 and recent > 1:
                    fps = (recent - 1) * 1e9 / window if window < self._window_ns else recent * 1e9 / window
            return CaptureStats(
                camera=self.name,
                state=self._state,
                frames=self._frames,
                drops=self._drops,
                reconnects=self._reconnects,
                errors=self._errors,
                fps=fps,
                last_error=self._last_error,
                input_size_px=latest.input_size_px if latest else None,
                output_size_px=latest.size_px if latest else None,
                processing_ms=self._processing_ms,
            )

    # -- capture thread -------------------------------------------------------------------------------

    def _fail(self, error: str) -> None:
        log.error("camera failed: %s", error, extra={"camera": self.name})
        with self._lock:
            self._state = WorkerState.FAILED
            self._last_error = error
            self._errors += 1

    def _run(self) -> None:
        try:
            self._capture()
        except Exception as exc:  # a bug in this module: never let it kill the thread silently
            log.exception("capture thread crashed", extra={"camera": self.name})
            self._fail(f"capture thread crashed: {type(exc).__name__}: {exc}")
        finally:
            with self._lock:
                if self._state is not WorkerState.FAILED:
                    self._state = WorkerState.STOPPED

    def _capture(self) -> None:
        assert self.source is not None
        source = self.source
        failures = 0  # consecutive failures without a frame in between
        while not self._stop.is_set():
            try:
                source.open()
                while not self._stop.is_set():
                    self._process(source.read(self._read_timeout_s))
                    failures = 0
                return
            except CameraConfigError as exc:
                self._fail(str(exc))
                return
            except SourceError as exc:
                if self._stop.is_set():  # e.g. a zenoh source closed by request_stop
                    return
                error = str(exc) or type(exc).__name__
                log.warning("camera source failed: %s", error, extra={"camera": self.name})
            except Exception as exc:  # a faulty source or pipeline: log it, keep the service, retry
                error = f"{type(exc).__name__}: {exc}"
                log.exception("camera capture failed unexpectedly", extra={"camera": self.name})
            finally:
                self._close_source()
            if self._stop.is_set():
                return
            delay = self._backoff.delay_s(failures)
            failures += 1
            with self._lock:
                self._state = WorkerState.RECONNECTING
                self._last_error = error
                self._errors += 1
            if self._stop.wait(delay):
                return
            with self._lock:
                self._reconnects += 1
            log.info("reconnecting camera source", extra={"camera": self.name, "after_s": delay})

    def _close_source(self) -> None:
        assert self.source is not None
        try:
            self.source.close()
        except Exception:  # a close that fails must not stop the reconnect loop
            log.exception("closing the camera source failed", extra={"camera": self.name})

    def _process(self, raw: RawFrame) -> None:
        received = self._clock.monotonic_ns()
        size = (int(raw.pixels.shape[1]), int(raw.pixels.shape[0]))
        if self._pipeline is None or self._pipeline.input_size_px != size:
            if self._pipeline is not None:
                log.warning("camera frame size changed", extra={"camera": self.name, "size_px": size})
            self._pipeline = self.config.build_pipeline(size)
        pixels = self._pipeline.apply(raw)
        jpeg = (
            encode_jpeg(pixels, self.config.jpeg_quality) if self.config.encoding is Encoding.JPEG else None
        )
        pixels = pixels.view()
        pixels.flags.writeable = False
        done = self._clock.monotonic_ns()
        with self._lock:
            frame = ProcessedFrame(
                camera=self.name,
                pixels=pixels,
                jpeg=jpeg,
                capture_ns=raw.capture_ns,
                received_monotonic_ns=received,
                sequence=self._frames,
                source_sequence=raw.sequence,
                processing_ns=done - received,
                input_size_px=size,
            )
            if self._latest is not None and not self._published:
                self._drops += 1
            self._latest, self._published = frame, False
            self._frames += 1
            self._arrivals.append(received)
            while received - self._arrivals[0] > self._window_ns:
                self._arrivals.popleft()
            if self._first_arrival_ns is None:
                self._first_arrival_ns = received
            ms = (done - received) / 1e6
            self._processing_ms = ms if self._frames == 1 else 0.9 * self._processing_ms + 0.1 * ms
            self._state = WorkerState.RUNNING
        if self._on_frame is not None:
            self._on_frame(self.name)
