"""The policy service: newest frame set + robot state (+ twin scene) -> runner -> ``policy.actions``.

Inference runs while an episode runs (``episode.events``; or always, with ``run_without_episode``): once when
the episode starts, on every ``robot.chunk_request``, and every ``retry_interval_ms`` until the episode's first
chunk went out; a request whose observation was rejected is retried ``reject_retry_ms`` later with the next one.
``added_latency_ms`` delays every chunk on purpose (rehearsing a slower model's timing). One worker task serves
the requests one at a time (a request arriving during an inference is served right after it); ``runner.infer``
runs on a worker thread, never on the event loop. An observation that is incomplete, stale (its oldest frame
captured more than ``max_observation_age_ms`` before the newest robot state, both on the devices' clock, so the
twin's simulated time works), missing a mapped camera, with a malformed image or a non-finite state is rejected:
counted by reason, logged (rate-limited) and kept as the last rejection for ``/readyz`` and ``/info``.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np

from vlacell.contracts.messages import (
    ActionChunk,
    ChunkRequest,
    ChunkTiming,
    EpisodeEvent,
    EpisodeEventKind,
    FrameSet,
    Observation,
    PixelFormat,
    RobotInfo,
    RobotState,
    SceneState,
)
from vlacell.contracts.reference import ActionMapping
from vlacell.contracts.topics import (
    EPISODE_EVENTS,
    POLICY_ACTIONS,
    POLICY_OBSERVATIONS,
    ROBOT_CHUNK_REQUEST,
    ROBOT_INFO,
    topic,
)
from vlacell.core.bus import Publisher, Subscription
from vlacell.core.cellclock import CellClock, stamp_now_ns
from vlacell.core.clock import SYSTEM_CLOCK, Clock
from vlacell.core.logs import RateLimitedLog
from vlacell.core.metrics import Histogram, Metric
from vlacell.core.runtime import Check, Service, ServiceRuntime, StartupError, freshness
from vlacell.policy.features import FeatureMapping
from vlacell.policy.runners.base import PolicyInput, PolicyOutput, PolicyRunner, RunnerError, make_runner
from vlacell.policy.settings import PolicySettings

log = logging.getLogger(__name__)
_EWMA_ALPHA = 0.2
#: this many chunks in a row that arrive after their last step make the service unready
UNUSABLE_CHUNKS_UNREADY = 3
#: exact lockstep: how often (host s) the newest frame set and state are looked at while waiting for the instant
EXACT_POLL_S = 0.002


def mapping_problem(robot: ActionMapping, policy: ActionMapping, robot_source: str) -> str | None:
    """Why a policy whose actions mean ``policy`` must not drive a robot that applies ``robot``; None if fine."""
    lines = robot.differences(policy)
    if not lines:
        return None
    return (
        f"the action mapping of {robot_source} differs from the policy's: {'; '.join(lines)}. Give the robot the "
        "policy's mapping (vlacell up / eval do it from the checkpoint's vlacell_conventions.json; by hand: "
        "VLACELL_ROBOT_ACTION_MAPPING__LINEAR_SCALE_MPS=...), or set allow_action_mapping_mismatch=true"
    )


async def in_daemon_thread[A, R](fn: Callable[[A], R], arg: A, name: str = "policy-infer") -> R:
    """``fn(arg)`` on a new daemon thread, awaited. Unlike ``asyncio.to_thread`` (whose executor the interpreter
    joins at exit), a process asked to stop mid-inference exits at once instead of finishing a seconds-long
    forward pass first. ``fn``'s exception is raised here; if the awaiting task is cancelled, the result is
    dropped when it comes."""
    loop = asyncio.get_running_loop()
    future: asyncio.Future[R] = loop.create_future()

    def settle(result: R | None, error: BaseException | None) -> None:
        if future.done():
            return
        if error is not None:
            future.set_exception(error)
        else:
            future.set_result(result)  # type: ignore[arg-type]

    def run() -> None:
        try:
            result: R | None = fn(arg)
            error: BaseException | None = None
        except BaseException as exc:  # noqa: BLE001  # handed to the awaiting task, which re-raises it
            result, error = None, exc
        try:
            loop.call_soon_threadsafe(settle, result, error)
        except RuntimeError:  # the loop closed while this ran: the process is stopping, nobody waits
            return

    threading.Thread(target=run, name=name, daemon=True).start()
    return await future


class Rejected(Exception):
    """An observation that must not be used: ``reason`` is the counter label, the message the detail."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason


class Latency:
    """Last value and EWMA of a latency in milliseconds."""

    def __init__(self) -> None:
        self.last_ms: float | None = None
        self.ewma_ms: float | None = None

    def add(self, ms: float) -> None:
        self.last_ms = ms
        self.ewma_ms = ms if self.ewma_ms is None else (1 - _EWMA_ALPHA) * self.ewma_ms + _EWMA_ALPHA * ms

    def as_dict(self) -> dict[str, float | None]:
        return {"last_ms": self.last_ms, "ewma_ms": self.ewma_ms}


class PolicyService(Service):
    """See the module docstring. ``runner`` may be injected (tests); by default it is built from settings."""

    name = "policy"

    def __init__(self, settings: PolicySettings, runner: PolicyRunner | None = None) -> None:
        self.settings = settings
        self.mapping = settings.runner_mapping()
        self.runner = runner if runner is not None else make_runner(settings.runner)
        self.loaded = False
        self.episode_id: str | None = None
        self.task = settings.default_task
        self.enabled = settings.run_without_episode
        self.generation = 0  # +1 per episode start / stop: a chunk of an older generation is discarded
        self.owner_losses = 0  # episodes ended because their owner (the recorder) vanished
        self._episode_owner = ""
        self.chunks_in_generation = 0
        self.chunks_published = self.requests = self.discarded = 0
        #: inferences that waited for a fresh frame set (and got one / gave up after fresh_frame_wait_ms)
        self.fresh_waits = self.fresh_timeouts = 0
        self.rejections: Counter[str] = Counter()
        self.last_rejection = ""
        self._last_rejected: tuple[str, int | None] | None = None
        self.latency = {"inference": Latency(), "observation_to_publish": Latency()}
        #: the policy's stages of the latency chain, every chunk published (ms on the cell's clock; a chunk's
        #: ``timing`` carries the same stamps into the recording)
        self.stages = Histogram("vlacell_policy_stage_ms", "the policy's stages of the latency chain (ms)")
        self._wanted, self._busy = asyncio.Event(), False
        #: when the standing chunk request arrived (the clock's ns): the earliest not yet answered by a chunk
        self._request_ns: int | None = None
        #: exact lockstep: the instant the standing request asks to be observed at (its stamp, the cell's ns);
        #: ``_exact`` whether the robot's last request asked for that (then only requests are answered)
        self._observe_at_ns: int | None = None
        self._exact = False
        #: exact lockstep: the newest request instant answered (a re-ask of it that crossed the answer is dropped)
        self._answered_ns = -1
        self._runner_lock = asyncio.Lock()
        self._warn = RateLimitedLog(log)
        self._subs: dict[str, Subscription[Any]] = {}
        self._clock: Clock = SYSTEM_CLOCK
        self._pubs: dict[str, Publisher[Any]] = {}
        self.mapping_problem: str | None = None  # set when the robot's action mapping is not the policy's
        self.robot_mapping: ActionMapping | None = None
        self.unusable_in_a_row = 0  # chunks published that arrived after their last step
        self.unusable_chunks = 0
        self.last_unusable = ""

    async def start(self, runtime: ServiceRuntime) -> None:
        self._clock = runtime.clock
        try:
            await asyncio.to_thread(self.runner.load)
        except (RunnerError, ImportError, OSError) as exc:
            raise StartupError(f"cannot load the {self.settings.runner.type} policy runner: {exc}") from exc
        self.loaded = True
        active = getattr(self.runner, "active_mapping", None)  # a checkpoint runner may fit its own cameras
        if isinstance(active, FeatureMapping):
            self.mapping = active
        conventions = self.runner.conventions()
        if conventions is not None:
            if conventions.state_convention != self.mapping.state_convention:
                log.info("state convention from the policy: %s", conventions.state_convention.model_dump())
            self.mapping = self.mapping.model_copy(update={"state_convention": conventions.state_convention})
            expected = self.settings.robot_action_mapping
            if expected is not None:
                problem = mapping_problem(expected, conventions.action_mapping, "the robot (as configured)")
                if problem and not self.settings.allow_action_mapping_mismatch:
                    raise StartupError(problem)
                if problem:
                    log.error("serving despite: %s", problem)
        bus = runtime.bus
        self._pubs = {
            "actions": bus.publisher(POLICY_ACTIONS),
            "observations": bus.publisher(POLICY_OBSERVATIONS),
        }
        for name in ("camera.frames", "robot.state", "sim.scene"):
            self._subs[name] = bus.subscribe(topic(name))
        runtime.consume(bus.subscribe(EPISODE_EVENTS), self._on_episode, "episode-events")
        runtime.consume(bus.subscribe(ROBOT_CHUNK_REQUEST), self._on_request, "requests")
        runtime.consume(bus.subscribe(ROBOT_INFO), self._on_robot_info, "robot-info")
        runtime.spawn(self._work(), "inference")
        runtime.spawn(self._retry(), "retry")
        runtime.spawn(self._watch_owner(runtime), "episode-owner")
        if self.enabled:
            self._wanted.set()

    async def stop(self) -> None:
        """Stop inferring and release the runner, without waiting for an inference in progress (it runs on a
        daemon thread and dies with the process: a stop never takes a forward pass's time)."""
        self.enabled = False
        if self._runner_lock.locked():
            log.info("stopping during an inference: not waiting for it to end")
            return
        async with self._runner_lock:
            await asyncio.to_thread(self.runner.close)

    async def _on_episode(self, event: EpisodeEvent) -> None:
        self.generation += 1
        self.chunks_in_generation = 0
        self._request_ns = None  # a request of the episode before is not this one's
        self._observe_at_ns = None
        self._answered_ns = -1
        if event.kind is EpisodeEventKind.STARTED:
            self.enabled = False
            async with self._runner_lock:
                await asyncio.to_thread(self.runner.reset)
            self.episode_id, self.task = event.episode_id, event.task or self.settings.default_task
            self._episode_owner = event.header.source
            self.enabled = True
            log.info("episode started", extra={"episode": event.episode_id, "task": self.task})
            self._wanted.set()
        elif event.episode_id == self.episode_id or self.episode_id is None:
            self.episode_id, self.task = None, self.settings.default_task
            self.enabled = self.settings.run_without_episode
            log.info("episode stopped", extra={"episode": event.episode_id, "outcome": str(event.outcome)})

    async def _watch_owner(self, runtime: ServiceRuntime) -> None:
        """An episode whose owner (the service that started it: the recorder) vanished is over: stop inferring."""
        while True:
            await asyncio.sleep(self.settings.liveness_period_ms / 1000)
            owner = self._episode_owner
            if self.episode_id is not None and owner and not runtime.bus.alive().get(owner):
                log.error("the episode owner vanished mid-episode: inference stops",
                          extra={"episode": self.episode_id, "owner": owner})  # fmt: skip
                self.owner_losses += 1
                self.generation += 1
                self.episode_id, self.task = None, self.settings.default_task
                self.enabled = self.settings.run_without_episode

    async def _on_robot_info(self, info: RobotInfo) -> None:
        """Learn whether the twin runs exact lockstep (then only requests are answered, from the first episode
        on); check the robot's action mapping against the policy's (once per change of the robot's)."""
        self._exact = info.lockstep_exact
        if info.action_mapping == self.robot_mapping:
            return
        self.robot_mapping = info.action_mapping
        conventions = self.runner.conventions()
        problem = (
            mapping_problem(
                info.action_mapping, conventions.action_mapping, f"the robot ({info.header.source})"
            )
            if conventions is not None
            else None
        )
        if problem and self.settings.allow_action_mapping_mismatch:
            log.error("serving despite: %s", problem)
            problem = None
        elif problem:
            log.error("%s: no chunks are published", problem)
        self.mapping_problem = problem

    async def _on_request(self, request: ChunkRequest) -> None:
        self.requests += 1
        self._exact = request.observe_at_stamp
        if self.enabled:
            if request.observe_at_stamp:
                # exact lockstep: the twin holds its time at the request; a re-ask repeats the same stamp
                stamp = request.header.stamp_ns
                if stamp <= self._answered_ns:
                    return  # answered already: the re-ask crossed the answer on its way
                self._observe_at_ns = max(stamp, self._observe_at_ns or stamp)
                self._request_ns = self._request_ns if self._request_ns is not None else stamp
            elif self._request_ns is None:
                self._request_ns = stamp_now_ns(self._clock)
            self._wanted.set()

    async def _retry(self) -> None:
        while True:
            await asyncio.sleep(self.settings.retry_interval_ms / 1000)
            if self.enabled and self.chunks_in_generation == 0 and not self._busy:
                self._wanted.set()

    async def _work(self) -> None:
        while True:
            await self._wanted.wait()
            self._wanted.clear()
            if self.enabled:
                self._busy = True
                try:
                    served = await self._serve()
                finally:
                    self._busy = False
                if not served and self.enabled:
                    # The request stands until a chunk goes out: try the next observation soon instead of
                    # waiting for the robot to ask again (a transient gap in the frame sets costs one frame).
                    await asyncio.sleep(self.settings.reject_retry_ms / 1000)
                    self._wanted.set()

    def _reject(self, reason: str, detail: str) -> None:
        """Count and log a rejection, once per observation (retries of the same frame set are not recounted)."""
        frames = self._subs["camera.frames"].latest if "camera.frames" in self._subs else None
        key = (reason, frames.header.stamp_ns if frames is not None else None)
        if key == self._last_rejected:
            return
        self._last_rejected = key
        self.rejections[reason] += 1
        self.last_rejection = f"{reason}: {detail}"[:500]
        self._warn.warning(f"reject:{reason}", "observation rejected", reason=reason, detail=detail[:500])

    def observe(self) -> tuple[PolicyInput, FrameSet, float]:
        """The runner's input, its frame set and age (ms). Raises :class:`Rejected` with the reason."""
        frames: FrameSet | None = self._subs["camera.frames"].latest
        state: RobotState | None = self._subs["robot.state"].latest
        if frames is None or state is None:
            raise Rejected("no_input", f"no {'frame set' if frames is None else 'robot state'} received yet")
        if not frames.complete:
            raise Rejected("incomplete", f"frame set incomplete: {frames.missing}")
        # The observation's time is its oldest capture, on the cameras' clock (the twin's simulated time for
        # its cameras, like the robot state's; wall clock on a real cell), not the frame set's tick time.
        stamp_ns = min((f.header.stamp_ns for f in frames.frames), default=frames.header.stamp_ns)
        age_ms = (state.header.stamp_ns - stamp_ns) / 1e6
        bound = self.settings.max_observation_age_ms
        if age_ms > bound:
            raise Rejected("stale", f"frame set {age_ms:.0f} ms old (bound {bound})")
        if -age_ms > bound:  # the newest robot state predates the frames: the state stream stalled
            raise Rejected(
                "stale_state", f"robot state {-age_ms:.0f} ms older than the frames (bound {bound})"
            )
        by_camera = {f.camera: f for f in frames.frames}
        images: dict[str, np.ndarray[Any, np.dtype[np.uint8]]] = {}
        cameras = self.mapping.cameras if not self.settings.uses_scene else {c: c for c in by_camera}
        for camera, key in cameras.items():
            frame = by_camera.get(camera)
            if frame is None:
                raise Rejected("missing_camera", f"camera {camera!r} ({key}) is not in the frame set")
            pixels = frame.pixels
            if frame.pixel_format is not PixelFormat.RGB8 or pixels is None:
                raise Rejected(
                    "bad_image", f"camera {camera!r}: {frame.pixel_format} frames are not supported"
                )
            if pixels.dtype != np.uint8 or pixels.ndim != 3 or pixels.shape[2] != 3:
                raise Rejected(
                    "bad_image", f"camera {camera!r}: {pixels.dtype} {pixels.shape}, want uint8 HxWx3"
                )
            images[key] = pixels
        vector = self.mapping.compose_state(state)
        if not bool(np.isfinite(vector).all()):
            raise Rejected("bad_state", f"state has non-finite values: {vector.tolist()}")
        scene: SceneState | None = self._subs["sim.scene"].latest
        if self.settings.uses_scene and scene is None:
            raise Rejected("no_scene", "the scripted expert needs sim.scene, none received yet")
        policy_input = PolicyInput(images=images, state=vector, task=self.task, stamp_ns=stamp_ns,
                                   scene=scene, gripper_position_m=state.gripper_position_m)  # fmt: skip
        return policy_input, frames, max(0.0, age_ms)

    async def _serve(self) -> bool:
        """One inference from the newest observation; False when it was rejected or failed (no chunk)."""
        started = time.perf_counter()
        generation = self.generation
        if self.mapping_problem is not None:
            self._reject("action_mapping", self.mapping_problem)
            return False
        observe_at = self._observe_at_ns
        if self._exact and observe_at is None:
            return True  # exact lockstep answers requests only (this was a retry with none standing)
        try:
            if observe_at is not None:
                await self._observation_at(observe_at)
            else:
                await self._fresh_frame()
            policy_input, frames, age_ms = self.observe()
            observation_ns = stamp_now_ns(self._clock)
            request_ns = self._request_ns  # the standing request this observation answers (None: a retry)
            async with self._runner_lock:
                t0 = time.perf_counter()
                start_ns = stamp_now_ns(self._clock)
                output = await in_daemon_thread(self.runner.infer, policy_input)
                # a slower model's timing, in the cell's time (not while it is held: the lockstep budget is that)
                if self.settings.added_latency_ms and observe_at is None:
                    await self._clock.sleep(self.settings.added_latency_ms / 1000)
                end_ns = stamp_now_ns(self._clock)
                self.latency["inference"].add((time.perf_counter() - t0) * 1000)
        except Rejected as exc:
            self._reject(exc.reason, str(exc))
            return False
        except RunnerError as exc:
            self._reject("inference_failed", str(exc))
            return False
        if not self.enabled or generation != self.generation:
            self.discarded += 1
            return True
        if request_ns is not None and self._request_ns == request_ns:
            self._request_ns = None  # answered, with any that came while it was computed
        if observe_at is not None:
            self._answered_ns = max(self._answered_ns, observe_at)
            if self._observe_at_ns == observe_at:
                self._observe_at_ns = None
        timing = ChunkTiming(frameset_stamp_ns=frames.header.stamp_ns, request_ns=request_ns,
                             observation_ns=observation_ns, inference_start_ns=max(observation_ns, start_ns),
                             inference_end_ns=max(observation_ns, start_ns, end_ns))  # fmt: skip
        published_ns = self._publish(policy_input, frames, output, timing)
        for stage, since_ns, until_ns in (
            ("frameset_to_observation", timing.frameset_stamp_ns, timing.observation_ns),
            ("observation_to_inference", timing.observation_ns, timing.inference_start_ns),
            ("inference", timing.inference_start_ns, timing.inference_end_ns),
            ("inference_to_chunk", timing.inference_end_ns, published_ns),
            ("request_to_chunk", timing.request_ns, published_ns),
        ):
            if since_ns is not None:
                self.stages.observe((until_ns - since_ns) / 1e6, stage=stage)
        self.latency["observation_to_publish"].add(age_ms + (time.perf_counter() - started) * 1000)
        return True

    async def _observation_at(self, stamp_ns: int) -> None:
        """Exact lockstep: wait until the newest frame set is complete and was captured at or after ``stamp_ns``
        (every frame) and the newest robot state (and scene, for the scripted expert) is of that instant too; the
        twin holds its time at the request, so these are the frames and state of that instant. Raises
        :class:`Rejected` after ``exact_frame_wait_s`` of host time without them."""
        frames_sub, state_sub = self._subs["camera.frames"], self._subs["robot.state"]
        deadline = time.monotonic() + self.settings.exact_frame_wait_s
        while True:
            frames: FrameSet | None = frames_sub.latest
            state: RobotState | None = state_sub.latest
            captured = min((f.header.stamp_ns for f in frames.frames), default=-1) if frames else -1
            at_instant = captured >= stamp_ns and state is not None and state.header.stamp_ns >= stamp_ns
            if self.settings.uses_scene:  # the scripted expert reads the scene of that instant too
                scene: SceneState | None = self._subs["sim.scene"].latest
                at_instant = at_instant and scene is not None and scene.header.stamp_ns >= stamp_ns
            if at_instant and frames is not None and frames.complete:
                return
            if time.monotonic() >= deadline:
                if at_instant and frames is not None:  # the cameras' own reason (which one is stale)
                    raise Rejected("incomplete", f"frame set incomplete: {frames.missing}")
                have = (
                    "no frame set"
                    if frames is None
                    else f"frames captured {(stamp_ns - captured) / 1e6:.0f} ms before"
                )
                raise Rejected("no_observation_at_request", f"{have} the request's instant "
                               f"after {self.settings.exact_frame_wait_s:g} s")  # fmt: skip
            await asyncio.sleep(EXACT_POLL_S)

    async def _fresh_frame(self) -> None:
        """Before an inference: unless the newest frame set arrived within ``fresh_frame_age_ms``, wait (at most
        ``fresh_frame_wait_ms`` of host time) for the next one. A chunk's step ``k`` is due ``k`` step periods
        after its capture, so an observation one camera period old makes the chunk lose its first step. Not while
        the twin holds its time for this policy (lockstep: no new frame comes until the chunk does)."""
        wait_ms = self.settings.fresh_frame_wait_ms
        sub = self._subs.get("camera.frames")
        if wait_ms <= 0 or sub is None or (isinstance(self._clock, CellClock) and self._clock.paused):
            return
        arrived = sub.counters.last_received_monotonic_ns  # on the bus's clock (the cell's, with the twin)
        if (
            arrived is not None
            and self._clock.monotonic_ns() - arrived <= self.settings.fresh_frame_age_ms * 1e6
        ):
            return
        while sub.get_nowait() is not None:  # what is queued arrived before this request
            pass
        try:
            await asyncio.wait_for(sub.get(), wait_ms / 1000)
            self.fresh_waits += 1
        except TimeoutError:
            self.fresh_timeouts += 1

    def _publish(
        self, policy_input: PolicyInput, frames: FrameSet, output: PolicyOutput, timing: ChunkTiming
    ) -> int:
        """Publish the chunk (and its observation); the chunk's publish stamp (ns)."""
        stamp = policy_input.stamp_ns
        period_ns = round(output.step_period_s * 1e9)
        steps = np.arange(1, output.actions.shape[0] + 1, dtype=np.int64)
        actions = self._pubs["actions"]
        header = actions.header(stamp_ns=stamp_now_ns(self._clock))
        actions.put(ActionChunk(header=header, observation_stamp_ns=stamp,
                                action_names=output.action_names, target_stamps_ns=stamp + steps * period_ns,
                                actions=np.ascontiguousarray(output.actions, dtype=np.float32),
                                timing=timing))  # fmt: skip
        self._check_usable(stamp + int(steps[-1]) * period_ns, len(steps), period_ns)
        observations = self._pubs["observations"]
        state_names = self.mapping.state
        observations.put(Observation(header=observations.header(stamp_ns=stamp), frames=frames,
                                     state_names=state_names, state=policy_input.state,
                                     task=policy_input.task))  # fmt: skip
        self.chunks_published += 1
        self.chunks_in_generation += 1
        return header.stamp_ns

    def _check_usable(self, last_step_ns: int, steps: int, period_ns: int) -> None:
        """A chunk whose last step is already past on the robot's clock (its newest state) can never be applied:
        count it; :data:`UNUSABLE_CHUNKS_UNREADY` in a row make the service unready with the reason."""
        state: RobotState | None = self._subs["robot.state"].latest
        if state is None:
            return
        late_ms = (state.header.stamp_ns - last_step_ns) / 1e6
        if late_ms < 0:
            self.unusable_in_a_row = 0
            return
        self.unusable_chunks += 1
        self.unusable_in_a_row += 1
        inference = self.latency["inference"].last_ms or 0.0
        self.last_unusable = (
            f"the chunk ({steps} steps x {period_ns / 1e6:.1f} ms = {steps * period_ns / 1e6:.0f} ms) was over "
            f"{late_ms:.0f} ms before it was published (inference {inference:.0f} ms): the robot can apply none "
            "of its steps. Use a checkpoint with longer chunks (chunk_size / n_action_steps), a faster device or "
            "model, or run the twin in lockstep (vlacell up --lockstep)"
        )
        self._warn.warning("unusable", "chunk published after its last step", detail=self.last_unusable)

    # -- health ---------------------------------------------------------------------------------------

    def checks(self, now_monotonic_ns: int) -> list[Check]:
        checks = [Check("runner", self.loaded, "loaded" if self.loaded else "not loaded")]
        if self.enabled:
            bound = self.settings.max_observation_age_ms
            checks += [
                freshness(self._subs[name], bound, now_monotonic_ns)
                for name in ("camera.frames", "robot.state")
            ]
        if self.mapping_problem is not None:
            checks.append(Check("action mapping", False, self.mapping_problem))
        if self.unusable_in_a_row >= UNUSABLE_CHUNKS_UNREADY:
            checks.append(
                Check("chunks usable", False, f"{self.unusable_in_a_row} in a row: {self.last_unusable}")
            )
        checks.append(Check("last rejection", True, self.last_rejection or "none"))
        return checks

    def metrics(self) -> list[Metric]:
        chunks = Metric("vlacell_policy_chunks_total", "counter", "action chunks published")
        requests = Metric("vlacell_policy_requests_total", "counter", "chunk requests received")
        rejected = Metric("vlacell_policy_rejections_total", "counter", "observations rejected, by reason")
        latency = Metric("vlacell_policy_latency_ms", "gauge", "inference and observation-to-publish latency")
        chunks.add(self.chunks_published)
        requests.add(self.requests)
        for reason, count in sorted(self.rejections.items()):
            rejected.add(count, reason=reason)
        for what, value in self.latency.items():
            for stat, ms in value.as_dict().items():
                if ms is not None:
                    latency.add(ms, what=what, stat=stat.removesuffix("_ms"))
        unusable = Metric(
            "vlacell_policy_unusable_chunks_total", "counter", "chunks published after their last step"
        )
        unusable.add(self.unusable_chunks)
        fresh = Metric("vlacell_policy_fresh_frame_waits_total", "counter",
                       "inferences that waited for the next frame set, by result")  # fmt: skip
        fresh.add(self.fresh_waits, result="arrived")
        fresh.add(self.fresh_timeouts, result="timeout")
        return [chunks, requests, rejected, latency, unusable, fresh, self.stages.metric()]

    def info(self) -> dict[str, Any]:
        """``GET /info``: the runner's description, latencies, the last rejection, the episode state."""
        return {
            "runner": self.runner.info(),
            "latency": {what: value.as_dict() for what, value in self.latency.items()},
            "chunks_published": self.chunks_published,
            "rejections": dict(self.rejections),
            "last_rejection": self.last_rejection,
            "unusable_chunks": self.unusable_chunks,
            "last_unusable": self.last_unusable,
            "action_mapping_problem": self.mapping_problem,
            "episode": {"id": self.episode_id, "task": self.task, "inference_enabled": self.enabled},
        }
