"""The camera service: capture workers per camera, synchronised frame sets on ``camera.frames``.

Each camera runs in its own :class:`~vlacell.camera.capture.CaptureWorker` thread (source -> pipeline ->
JPEG). A publisher task on the event loop decides when a set goes out (``frame_set_timing``, see
:mod:`vlacell.camera.timing`):

- ``arrival`` (default): as soon as every required camera has a frame newer than the last set's. The workers
  announce each new frame through one :class:`~vlacell.core.bridge.BridgeQueue` (the thread-to-loop
  crossing), so the set leaves when its last frame is processed, within the rate bounds of that module.
- ``tick``: at ``output_rate_hz`` on an absolute schedule of the runtime clock (tick ``k`` is due at ``start +
  k * period``: no drift; a tick that is more than a period late is skipped and counted, never bunched).

Either way it takes every camera's newest frame, assembles them with :func:`~vlacell.camera.sync.assemble`
and publishes a ``FrameSet``:

- one ``CameraFrame`` per fresh camera: ``rgb8`` pixels or the ``jpeg`` bitstream (per camera config),
  ``header.stamp_ns`` = capture time, ``header.seq`` = the camera's frame number, ``frame_id`` = its name;
- ``FrameSet.header.stamp_ns`` = the publish time (the runtime clock's wall reading); ``complete`` /
  ``missing`` per the rules of
  :mod:`vlacell.camera.sync` (a stale frame is left out with the reason, never reused).

Readiness: every required camera has a frame younger than its staleness bound, and frame sets are going out.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import deque
from collections.abc import Mapping

from vlacell.camera.capture import Backoff, CaptureWorker, WorkerState
from vlacell.camera.config import CameraConfig
from vlacell.camera.settings import CameraSettings
from vlacell.camera.sources.base import FrameSource, SourceContext
from vlacell.camera.sync import Assembly, ProcessedFrame, assemble, frame_age_ns
from vlacell.camera.timing import WAIT_GAIN_PERIODS, FrameSetTiming, arrival_wait_ns, wait_gain_ns
from vlacell.contracts.messages import CameraFrame, FrameSet, Header, PixelFormat
from vlacell.contracts.topics import CAMERA_FRAMES, Delivery
from vlacell.core.bridge import BridgeQueue, QueueClosed
from vlacell.core.bus import BusError, Publisher
from vlacell.core.cellclock import CellClock, stamp_now_ns
from vlacell.core.logs import RateLimitedLog
from vlacell.core.metrics import Histogram, Metric
from vlacell.core.runtime import Check, Service, ServiceRuntime
from vlacell.core.shutdown import ShutdownWatch

log = logging.getLogger(__name__)

#: on the cell's clock, how often (host seconds) a waiting tick checks whether the twin holds the time
HELD_POLL_S = 0.02

#: capture-to-publish latencies kept per camera (for /metrics and benchmarks)
LATENCY_WINDOW = 4096


class CameraService(Service):
    """See the module docstring. ``cameras`` default to the settings' (file or list); ``sources`` may inject
    a ready-made source per camera name (tests). Raises
    :class:`~vlacell.camera.config.CameraConfigError` for an unusable camera configuration."""

    name = "camera"

    def __init__(
        self,
        settings: CameraSettings,
        cameras: list[CameraConfig] | None = None,
        *,
        sources: Mapping[str, FrameSource] | None = None,
    ) -> None:
        self.settings = settings
        self.cameras = cameras if cameras is not None else settings.camera_configs()
        self._sources = dict(sources or {})
        self.workers: dict[str, CaptureWorker] = {}
        self.runtime: ServiceRuntime | None = None
        self._pub: Publisher[FrameSet] | None = None
        self._required = {c.name for c in self.cameras if c.required}
        self._stale_ns = {c.name: c.stale_after_ns for c in self.cameras}
        self._wire: dict[str, tuple[int, CameraFrame]] = {}
        self._warn = RateLimitedLog(log)
        self._watch = ShutdownWatch()
        self._stopping = False
        self.sets_published = 0
        self.sets_incomplete = 0
        self.ticks_skipped = 0
        self.last_assembly: Assembly | None = None
        self.last_publish_monotonic_ns: int | None = None
        self._published_seq: dict[str, int] = {}  # camera -> sequence of its frame in the last published set
        self._arrivals: BridgeQueue[str] | None = None  # cameras announcing a new frame (arrival timing)
        #: per camera: publish time minus capture time of every frame published (ns, newest last)
        self.latency_ns: dict[str, deque[int]] = {c.name: deque(maxlen=LATENCY_WINDOW) for c in self.cameras}
        #: the chain's first stage, every frame published: capture -> its frame set published (ms, per camera)
        self.capture_to_set = Histogram(
            "vlacell_camera_capture_to_set_ms", "capture to its frame set published, per camera (ms)"
        )

    @property
    def shutting_down(self) -> bool:
        """A stop was requested (SIGTERM / SIGINT, or :meth:`stop`): long-lived responses end."""
        return self._stopping or self._watch.triggered

    async def start(self, runtime: ServiceRuntime) -> None:
        self.runtime = runtime
        settings = self.settings
        context = SourceContext(clock=runtime.clock, bus=runtime.bus)
        backoff = Backoff(settings.reconnect_initial_s, settings.reconnect_max_s)
        self._pub = runtime.bus.publisher(CAMERA_FRAMES)
        if settings.frame_set_timing is FrameSetTiming.ARRIVAL:
            self._arrivals = BridgeQueue(asyncio.get_running_loop(), Delivery.LATEST, depth=1)
        for camera in self.cameras:
            self.workers[camera.name] = CaptureWorker(
                camera,
                context=context,
                source=self._sources.get(camera.name),
                read_timeout_s=settings.read_timeout_s,
                backoff=backoff,
                on_frame=self._arrivals.put if self._arrivals is not None else None,
            )
        for worker in self.workers.values():
            worker.start()
        self._watch.install()
        runtime.spawn(self._publish_loop(), "camera-publish")
        log.info("camera service started", extra={"cameras": list(self.workers)})

    async def stop(self) -> None:
        """Stop every capture thread (they are asked together, then joined within ~40 % of the shutdown
        budget; a thread stuck in an uninterruptible device read is left to end on its own)."""
        self._stopping = True
        self._watch.uninstall()
        if self._arrivals is not None:
            self._arrivals.close()
        for worker in self.workers.values():
            worker.request_stop()
        budget_s = self.settings.shutdown_timeout_ms / 1000 * 0.4
        stuck = await asyncio.to_thread(self._join_all, budget_s)
        if stuck:
            log.warning("capture threads still in a device read at stop", extra={"cameras": stuck})

    def _join_all(self, budget_s: float) -> list[str]:
        deadline = time.monotonic() + budget_s
        return [w.name for w in self.workers.values() if not w.join(max(0.0, deadline - time.monotonic()))]

    # -- publishing (event loop) ----------------------------------------------------------------------

    async def _publish_loop(self) -> None:
        if self._arrivals is not None:
            await self._arrival_loop(self._arrivals)
        else:
            await self._tick_loop()

    async def _arrival_loop(self, arrivals: BridgeQueue[str]) -> None:
        """Arrival timing: publish when :func:`~vlacell.camera.timing.arrival_wait_ns` says so (a fresh set
        counts as ready unless :meth:`_worth_waiting` for lagging cameras); between, wait
        for the next frame's announcement, at most until that time (and at most :data:`HELD_POLL_S` of host
        time, so that the runtime clock's own pace, the cell's time included, decides). While the twin holds
        the cell's time (lockstep), fresh frames go out at once: the minimum gap would never pass."""
        assert self.runtime is not None
        clock = self.runtime.clock
        period_ns = round(1e9 / self.settings.output_rate_hz)
        last_ns = clock.monotonic_ns()
        while True:
            fresh = self._fresh_frames()
            held = isinstance(clock, CellClock) and clock.paused
            ready = fresh and (held or not self._worth_waiting(period_ns))
            wait_ns = arrival_wait_ns(clock.monotonic_ns(), last_ns, ready, period_ns)
            if wait_ns == 0 or (fresh and held):
                self.publish_once()
                last_ns = clock.monotonic_ns()
                continue
            try:
                await asyncio.wait_for(arrivals.get(), min(wait_ns / 1e9, HELD_POLL_S))
            except TimeoutError:
                pass
            except QueueClosed:
                return

    async def _tick_loop(self) -> None:
        assert self.runtime is not None
        clock = self.runtime.clock
        period_ns = round(1e9 / self.settings.output_rate_hz)
        start_ns = clock.monotonic_ns()
        tick = 0
        while True:
            tick += 1
            due_ns = start_ns + tick * period_ns
            late_ns = clock.monotonic_ns() - due_ns
            if late_ns < 0:
                if isinstance(clock, CellClock):
                    await self._until_tick_or_held(clock, due_ns)
                else:
                    await clock.sleep(-late_ns / 1e9)
            elif late_ns > period_ns:  # the loop was held up: skip the ticks that are gone
                skipped = late_ns // period_ns
                tick += skipped
                self.ticks_skipped += skipped
            self.publish_once()

    async def _until_tick_or_held(self, clock: CellClock, due_ns: int) -> None:
        """On the cell's clock: wait until its time reaches the tick. While the twin holds the time for the
        policy (lockstep), a tick would never come: publish as soon as every required camera has a frame newer
        than the last set (the frames the twin rendered just before it stopped the time)."""
        while True:
            try:
                await asyncio.wait_for(clock.sleep_until(due_ns), HELD_POLL_S)
                return
            except TimeoutError:
                if clock.paused and self._fresh_frames():
                    return

    def _worth_waiting(self, period_ns: int) -> bool:
        """Whether the required cameras' newest frames lag each other so that waiting for the lagging ones'
        next frames makes a younger set (:func:`~vlacell.camera.timing.wait_gain_ns`)."""
        captures = [f.capture_ns for name in self._required if (f := self.workers[name].latest()) is not None]
        return wait_gain_ns(captures, period_ns) >= WAIT_GAIN_PERIODS * period_ns

    def _fresh_frames(self) -> bool:
        """Whether every required camera's newest frame is newer than the one in the last published set
        (with no required camera: whether any camera's is)."""

        def new(name: str) -> bool:
            latest = self.workers[name].latest()
            return latest is not None and latest.sequence > self._published_seq.get(name, -1)

        if self._required:
            return all(new(name) for name in self._required)
        return any(new(name) for name in self.workers)

    def publish_once(self) -> FrameSet:
        """Assemble and publish one frame set now (the publisher task's tick; tests call it directly)."""
        assert self.runtime is not None and self._pub is not None
        clock = self.runtime.clock
        now_ns, now_mono = clock.now_ns(), clock.monotonic_ns()
        assembly = self.assemble(now_ns, now_mono)
        frames = tuple(self._wire_frame(frame) for frame in assembly.frames)
        message = FrameSet(
            header=self._pub.header(stamp_ns=stamp_now_ns(clock)),
            frames=frames,
            complete=assembly.complete,
            missing=assembly.missing,
        )
        try:
            self._pub.put(message)
        except BusError as exc:
            self._warn.warning("publish", "frame set not published", error=str(exc))
            return message
        published_ns = stamp_now_ns(clock)
        for frame in assembly.frames:
            self.workers[frame.camera].mark_published(frame.sequence)
            self._published_seq[frame.camera] = frame.sequence
            self.latency_ns[frame.camera].append(published_ns - frame.capture_ns)
            self.capture_to_set.observe((published_ns - frame.capture_ns) / 1e6, camera=frame.camera)
        self.sets_published += 1
        self.sets_incomplete += 0 if assembly.complete else 1
        self.last_assembly = assembly
        self.last_publish_monotonic_ns = now_mono
        return message

    def assemble(self, now_ns: int, now_monotonic_ns: int) -> Assembly:
        """The frame set the workers' latest frames make at this time (no publishing)."""
        latest = {name: worker.latest() for name, worker in self.workers.items()}
        failed = {n: w.last_error for n, w in self.workers.items() if w.state is WorkerState.FAILED}
        return assemble(
            latest, self._required, self._stale_ns, now_ns, now_monotonic_ns=now_monotonic_ns, failed=failed
        )

    def _wire_frame(self, frame: ProcessedFrame) -> CameraFrame:
        """The ``CameraFrame`` of a processed frame, built once per frame (a frame may be in several sets)."""
        cached = self._wire.get(frame.camera)
        if cached is not None and cached[0] == frame.sequence:
            return cached[1]
        width, height = frame.size_px
        header = Header(
            stamp_ns=frame.capture_ns, seq=frame.sequence, source=self.name, frame_id=frame.camera
        )
        if frame.jpeg is not None:
            wire = CameraFrame(header=header, camera=frame.camera, width_px=width, height_px=height,
                               pixel_format=PixelFormat.JPEG, jpeg=frame.jpeg)  # fmt: skip
        else:
            wire = CameraFrame(header=header, camera=frame.camera, width_px=width, height_px=height,
                               pixel_format=PixelFormat.RGB8, pixels=frame.pixels)  # fmt: skip
        self._wire[frame.camera] = (frame.sequence, wire)
        return wire

    # -- status, health, metrics ----------------------------------------------------------------------

    def checks(self, now_monotonic_ns: int) -> list[Check]:
        if self.runtime is None:
            return [Check("cameras", False, "not started")]
        assembly = self.assemble(self.runtime.clock.now_ns(), now_monotonic_ns)
        checks = []
        for name, worker in self.workers.items():
            required = name in self._required
            reason = assembly.all_missing.get(name)
            if reason is None:
                age_ms = assembly.ages_ns[name] / 1e6
                detail = f"{worker.state.value}, last frame {age_ms:.0f} ms old"
            else:
                detail = reason if required else f"optional, left out: {reason}"
            checks.append(Check(f"camera {name}", reason is None or not required, detail))
        last = self.last_publish_monotonic_ns
        period_ns = 1e9 / self.settings.output_rate_hz
        if last is None:
            checks.append(Check("frame sets", False, "none published yet"))
        else:
            age_ms = (now_monotonic_ns - last) / 1e6
            ok = now_monotonic_ns - last <= max(10 * period_ns, 0.5e9)
            checks.append(
                Check("frame sets", ok, f"{self.sets_published} published, last {age_ms:.0f} ms ago")
            )
        return checks

    def metrics(self) -> list[Metric]:
        fps = Metric("vlacell_camera_fps", "gauge", "frames processed per second, measured")
        frames = Metric("vlacell_camera_frames_total", "counter", "frames captured and processed")
        drops = Metric("vlacell_camera_drops_total", "counter", "processed frames replaced before publishing")
        reconnects = Metric("vlacell_camera_reconnects_total", "counter", "source re-opens after a failure")
        errors = Metric("vlacell_camera_errors_total", "counter", "source and pipeline failures")
        age = Metric("vlacell_camera_frame_age_seconds", "gauge", "age of the latest processed frame")
        processing = Metric(
            "vlacell_camera_processing_seconds", "gauge", "pipeline + encoding time (average)"
        )
        latency = Metric("vlacell_camera_publish_latency_seconds", "gauge", "capture to publish, last frame")
        state = Metric("vlacell_camera_state", "gauge", "1 for the capture worker's current state")
        cpu = Metric("vlacell_camera_cpu_seconds_total", "counter", "CPU time of the camera's capture thread")
        now_ns, now_mono = (
            (self.runtime.clock.now_ns(), self.runtime.clock.monotonic_ns()) if self.runtime else (0, 0)
        )
        for name, worker in self.workers.items():
            stats = worker.stats(now_mono)
            fps.add(stats.fps, camera=name)
            frames.add(stats.frames, camera=name)
            drops.add(stats.drops, camera=name)
            reconnects.add(stats.reconnects, camera=name)
            errors.add(stats.errors, camera=name)
            processing.add(stats.processing_ms / 1e3, camera=name)
            frame = worker.latest()
            if frame is not None:
                age.add(frame_age_ns(frame, now_ns, now_mono) / 1e9, camera=name)
            if self.latency_ns[name]:
                latency.add(self.latency_ns[name][-1] / 1e9, camera=name)
            cpu_s = worker.cpu_time_s()
            if cpu_s is not None:
                cpu.add(cpu_s, camera=name)
            for value in WorkerState:
                state.add(1 if stats.state is value else 0, camera=name, state=value.value)
        sets = Metric("vlacell_camera_sets_total", "counter", "frame sets published")
        sets.add(self.sets_published - self.sets_incomplete, complete="true")
        sets.add(self.sets_incomplete, complete="false")
        skew = Metric("vlacell_camera_set_skew_seconds", "gauge", "capture-time spread in the last frame set")
        skew.add(self.last_assembly.skew_ns / 1e9 if self.last_assembly else 0.0)
        skipped = Metric(
            "vlacell_camera_ticks_skipped_total", "counter", "output ticks skipped (loop held up)"
        )
        skipped.add(self.ticks_skipped)
        return [
            fps,
            frames,
            drops,
            reconnects,
            errors,
            age,
            processing,
            latency,
            state,
            cpu,
            sets,
            skew,
            skipped,
            self.capture_to_set.metric(),
        ]
