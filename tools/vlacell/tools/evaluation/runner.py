"""Running a suite through real cells: every trial an episode over the recorder's HTTP API, scored on the twin.

Each cell is the whole stack as processes (robot on the twin, camera, policy, recorder) launched by
:mod:`vlacell.tools.launch` on the cell's clock, in exact lockstep (``lockstep_exact``): the twin runs as fast as
the cores allow, and at every chunk request it holds its time until the policy's answer, computed from the
cameras rendered at the request's instant, is queued (``lockstep_budget_ms`` later in the cell's time). So a
trial gives the same trajectory on an idle or a loaded machine. Per trial: ``POST /episodes`` with the trial's
scene and prompt (the twin resets to it, every topic is recorded to MCAP), then ``sim.task`` / ``sim.scene``
(and ``robot.state``, for how near the TCP came to the cube) are watched on the cell's clock, fed to the
:class:`~.scoring.TrialWatch` in stamp order (:class:`~.scoring.StampOrder`), until the task is done
(:meth:`~.scoring.TrialWatch.done`) or the trial's time limit of cell time passed, then the episode is stopped
(``success`` / ``failure``). ``parallel`` cells run side by side (their own cell names and ports), taking trials
from one queue.

Results go to ``out/trials.jsonl`` as each trial ends (one JSON object per line, flushed): an interrupted run
(Ctrl-C, a crash) keeps every finished trial, and ``resume`` skips them. Threading: one asyncio loop; the cells'
processes are children of this one and are stopped when it ends.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

from vlacell.contracts.messages import ClockTick, Message, RobotState, SceneState, TaskStatus
from vlacell.contracts.topics import CELL_CLOCK, ROBOT_STATE, SIM_SCENE, SIM_TASK, Delivery
from vlacell.core.bus import Bus, Received, Subscription
from vlacell.core.cellclock import CellClock
from vlacell.tools.episode import ApiError, call, http_text
from vlacell.tools.evaluation.plan import Suite, Trial
from vlacell.tools.evaluation.scoring import StampOrder, TrialWatch
from vlacell.tools.launch import Cell, CellError, CellPlan, policy_action_mapping

log = logging.getLogger(__name__)

#: a trial that takes this many times its cell-time limit in host time is abandoned (the cell is stuck)
WALL_LIMIT_FACTOR = 20.0
#: the scene counts as reset to the trial's when every cube lies within this of its place (m)
RESET_TOLERANCE_M = 0.01


class EvalError(RuntimeError):
    """The evaluation cannot go on (a cell did not start; the output folder is taken)."""


@dataclass(frozen=True)
class EvalOptions:
    """What to run and how (see ``vlacell eval --help``)."""

    suite: Suite
    out: Path
    policy: str = "scripted"
    policy_path: Path | None = None
    trials_per_case: int = 1
    seed: int = 0
    parallel: int = 1
    resume: bool = False
    time_limit_s: float | None = None
    camera_size: tuple[int, int] | None = None
    lockstep: bool = True
    #: exact lockstep: every chunk request holds the twin's time until its answer (one scene, one trajectory);
    #: False: the policy computes while the twin runs on, which holds only when the queue runs dry
    lockstep_exact: bool = True
    lockstep_budget_ms: float = 0.0
    ready_timeout_s: float = 180.0
    only: tuple[str, ...] = ()
    extra_args: dict[str, tuple[str, ...]] = field(default_factory=dict)
    #: the first tag of every episode (``eval``; ``collect`` for demonstrations)
    purpose: str = "eval"
    #: a checkpoint's runner resizes camera images to its own size (area interpolation, as the export does)
    resize_images: bool = False
    #: the robot asks for the next chunk when this fraction of the last one is left (None: the robot's default)
    chunk_request_threshold: float | None = None
    #: how the robot merges overlapping chunks (a :class:`MergeStrategy` value; None: the robot's default)
    merge_strategy: str | None = None

    def jobs(self) -> list[Job]:
        """Every (trial, repetition) to run, in suite order (``only``: those tests)."""
        trials = [t for t in self.suite.trials if not self.only or t.test in self.only]
        return [Job(t, rep) for t in trials for rep in range(1, self.trials_per_case + 1)]


@dataclass(frozen=True)
class Job:
    """One run of one trial."""

    trial: Trial
    rep: int

    @property
    def key(self) -> str:
        return f"{self.trial.id}#{self.rep}"


def policy_args(options: EvalOptions) -> tuple[str, ...]:
    """The policy service's arguments for ``options.policy`` (scripted, random) or a checkpoint."""
    if options.policy_path is not None:
        runner: dict[str, Any] = {"type": "lerobot", "policy_path": str(options.policy_path.resolve())}
        if options.resize_images:
            runner["resize_images"] = True
        return ("--runner", json.dumps(runner))
    if options.policy == "random":
        return ("--runner", json.dumps({"type": "random", "seed": options.seed}))
    if options.policy == "scripted":
        return ()
    raise ValueError(f"unknown policy {options.policy!r}: scripted, random, or a --policy-path")


def cell_plan(options: EvalOptions, index: int) -> CellPlan:
    """The launch plan of evaluation cell ``index``: lockstep on the cell's clock, recordings in ``out``."""
    robot: list[str] = []
    if options.camera_size is not None:
        width, height = options.camera_size
        sizes = {key: [width, height] for key in ("top", "side", "wrist")}
        robot += ["--backend", json.dumps({"type": "mujoco", "model": {"camera_sizes": sizes}})]
    if options.lockstep_budget_ms:
        robot += ["--lockstep-budget-ms", str(options.lockstep_budget_ms)]
    if options.lockstep and options.lockstep_exact:
        robot.append("--lockstep-exact")
    if options.chunk_request_threshold is not None:
        robot += ["--chunk-request-threshold", str(options.chunk_request_threshold)]
    if options.merge_strategy is not None:
        robot += ["--merge-strategy", options.merge_strategy]
    extra = {
        "robot": (*robot, *options.extra_args.get("robot", ())),
        "policy": (*policy_args(options), *options.extra_args.get("policy", ())),
        "camera": options.extra_args.get("camera", ()),
        # the twin's raw device streams are in the frame sets already: not recorded twice
        "recorder": ("--exclude", "camera.device", *options.extra_args.get("recorder", ())),
    }
    mapping, _ = policy_action_mapping(options.policy_path)
    return CellPlan(
        action_mapping=mapping,
        cell=f"eval{os.getpid() % 100000}x{index}",
        http_ports={},
        log_dir=options.out / "logs" / f"cell{index}",
        recordings_dir=options.out / "recordings",
        extra_args=extra,
        log_level="WARNING",
        clock="cell",
        lockstep=options.lockstep,
    )


def read_done(path: Path) -> dict[str, dict[str, Any]]:
    """The trials already in ``trials.jsonl`` (by job key). A torn last line (a crash mid-write) is skipped."""
    done: dict[str, dict[str, Any]] = {}
    if not path.exists():
        return done
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except ValueError:
            log.warning("skipping an unreadable line of %s", path)
            continue
        if isinstance(row, dict) and isinstance(row.get("key"), str):
            done[row["key"]] = row
    return done


def _scene_matches(scene: SceneState, trial: Trial) -> bool:
    cubes = {o.color: o for o in scene.objects if o.kind == "cube"}
    for spec in trial.scenario.cubes:
        obj = cubes.get(spec.color)
        if obj is None or math.dist(obj.position_m[:2], spec.position_m) > RESET_TOLERANCE_M:
            return False
    return len(cubes) == len(trial.scenario.cubes)


class Worker:
    """One evaluation cell and this process's bus session in it."""

    def __init__(self, options: EvalOptions, index: int) -> None:
        self.options = options
        self.index = index
        self.cell = Cell(cell_plan(options, index))
        self.clock = CellClock()
        self.bus: Bus | None = None
        self.rtf_samples: list[float] = []

    async def start(self) -> None:
        """Start the cell's processes and wait until every service is ready. Raises :class:`EvalError`."""
        try:
            await asyncio.to_thread(self.cell.start)
            await asyncio.to_thread(self.cell.wait_ready, self.options.ready_timeout_s)
        except CellError as exc:
            raise EvalError(f"evaluation cell {self.index} did not start: {exc}") from exc
        self.bus = Bus(self.cell.bus_settings(), cell=self.cell.plan.cell, service="eval", clock=self.clock)
        await self.bus.open()
        self.bus.subscribe(CELL_CLOCK, callback=lambda received: self._tick(received.message))

    def _tick(self, tick: ClockTick) -> None:
        """Delivery thread: this process follows the cell's time."""
        self.clock.advance(tick.header.stamp_ns, real_time_factor=tick.real_time_factor, paused=tick.paused)

    async def stop(self) -> dict[str, int]:
        if self.bus is not None:
            await self.bus.close()
        return await asyncio.to_thread(self.cell.stop)

    @property
    def recorder_url(self) -> str:
        return self.cell.launched["recorder"].url

    async def run(self, job: Job) -> dict[str, Any]:
        """Run one trial; the result row (see the module docstring). Never raises for a failed trial: an error
        is in the row's ``error``."""
        assert self.bus is not None
        trial = job.trial
        limit_s = self.options.time_limit_s or trial.time_limit_s
        wall0 = time.monotonic()
        task = self.bus.subscribe(SIM_TASK, delivery=Delivery.LOSSLESS, depth=4096)
        scene = self.bus.subscribe(SIM_SCENE, delivery=Delivery.LOSSLESS, depth=4096)
        robot = self.bus.subscribe(ROBOT_STATE, delivery=Delivery.LOSSLESS, depth=4096)
        row: dict[str, Any] = {"key": job.key, "trial": trial.id, "test": trial.test, "variant": trial.variant,
                               "rep": job.rep, "cell": self.cell.plan.cell, "prompt": trial.prompt,
                               "time_limit_s": limit_s}  # fmt: skip
        episode_id: str | None = None
        outcome = "aborted"  # until the trial ends on its own (an interrupt stops the episode as aborted)
        held_before = await asyncio.to_thread(self._robot_counters)
        try:
            body = {"task": trial.prompt, "scenario": {"scenario": trial.scenario.model_dump(mode="json")},
                    "tags": [self.options.purpose, self.options.suite.spec.name, trial.id]}  # fmt: skip
            info = await asyncio.to_thread(call, f"{self.recorder_url}/episodes", "POST", body)
            episode_id = info["id"]
            row["episode"], row["mcap"] = episode_id, str(self.cell.plan.recordings_dir / info["file"])
            watch = await self._follow(trial, _Watched(task, scene, robot), limit_s, wall0)
            score = watch.result()
            row.update(picked=score.picked, placed=score.placed, taken=score.taken, correct=score.correct,
                       correct_place=score.correct_place, found_box=score.found_box, duration_s=score.duration_s,
                       ended_early=watch.done(), error=None, approach_m=_m(score.approach_m),
                       closed_at_m=_m(score.closed_at_m), closed_above_m=_m(score.closed_above_m))  # fmt: skip
            outcome = "success" if score.placed else "failure"
        except (ApiError, OSError, TimeoutError, KeyError) as exc:
            row.update(error=f"{type(exc).__name__}: {exc}")
        finally:
            task.close()
            scene.close()
            robot.close()
            if episode_id is not None:
                try:
                    note = f"vlacell {self.options.purpose} {trial.id}"
                    await asyncio.to_thread(call, f"{self.recorder_url}/episodes/{episode_id}/stop", "POST",
                                            {"outcome": outcome, "notes": note})  # fmt: skip
                except (ApiError, OSError) as exc:
                    row["error"] = row.get("error") or f"stopping the episode: {exc}"
        held_after = await asyncio.to_thread(self._robot_counters)
        row.update(
            {name: round(held_after.get(name, 0.0) - held_before.get(name, 0.0), 3) for name in held_after}
        )
        row["wall_s"] = round(time.monotonic() - wall0, 3)
        row["real_time_factor"] = round(self.clock.real_time_factor, 3)
        self.rtf_samples.append(self.clock.real_time_factor)
        return row

    def _robot_counters(self) -> dict[str, float]:
        """The robot's lockstep counters now (host seconds held for the policy, holds ended by the timeout);
        empty when its metrics cannot be read (they only annotate a trial)."""
        try:
            text = http_text(f"{self.cell.launched['robot'].url}/metrics", timeout_s=5.0)
        except OSError:
            return {}
        wanted = {"vlacell_robot_lockstep_held_seconds_total": "held_s",
                  "vlacell_robot_lockstep_timeouts_total": "hold_timeouts"}  # fmt: skip
        out: dict[str, float] = {}
        for line in text.splitlines():
            name = line.split("{", 1)[0].split(" ", 1)[0]
            if name in wanted:
                out[wanted[name]] = float(line.rsplit(" ", 1)[1])
        return out

    async def _follow(
        self,
        trial: Trial,
        subs: _Watched,
        limit_s: float,
        wall0: float,
    ) -> TrialWatch:
        """Wait for the trial's scene, then feed the watch until the task is done or the time is up."""
        wall_limit = WALL_LIMIT_FACTOR * limit_s + 60.0
        while True:  # the twin resets to the trial's scene (older scenes are the previous trial's)
            within = max(1.0, wall_limit - (time.monotonic() - wall0))
            got = await next_within(subs.scene, within)
            if got is None:
                raise TimeoutError(f"no scene of the trial within {within:.0f} s of host time")
            received = got
            if _scene_matches(received.message, trial):
                break
        start_ns = received.message.header.stamp_ns
        deadline_ns = start_ns + round(limit_s * 1e9)
        watch = TrialWatch(trial, start_ns, end_ns=deadline_ns)  # what came after the limit does not count
        watch.scene(received.message)
        order = StampOrder(STREAMS)
        while self.clock.now_ns() < deadline_ns and not watch.done():
            if time.monotonic() - wall0 > wall_limit:
                raise TimeoutError(f"the cell took over {wall_limit:.0f} s of host time for {limit_s:.0f} s")
            await _drain(subs, order, watch, timeout_s=0.5)
        await _finish(subs, order, watch, watch.ended_ns or deadline_ns, FINISH_WAIT_S)
        return watch


async def next_within[M: Message](sub: Subscription[M], timeout_s: float) -> Received[M] | None:
    """The subscription's next sample, or None after ``timeout_s``. Unlike ``asyncio.wait_for``, a cancellation
    of the caller (Ctrl-C) that coincides with the timeout is never turned into a timeout and lost."""
    getter = asyncio.ensure_future(sub.get())
    try:
        done, _ = await asyncio.wait({getter}, timeout=timeout_s)
    finally:
        if not getter.done():
            getter.cancel()
    return getter.result() if getter in done else None


@dataclass(frozen=True)
class _Watched:
    """The subscriptions a trial is scored from."""

    task: Subscription[TaskStatus]
    scene: Subscription[SceneState]
    robot: Subscription[RobotState]


#: the streams a trial is scored from, in the order samples of one instant are fed
STREAMS = ("task", "scene", "robot")
#: host seconds a trial's end waits for every stream to reach it
FINISH_WAIT_S = 5.0


def _m(value: float | None) -> float | None:
    """A distance for the result row: metres to 0.1 mm."""
    return None if value is None else round(value, 4)


def _feed(watch: TrialWatch, released: list[tuple[str, object]]) -> None:
    for stream, item in released:
        if stream == "task":
            watch.task(cast(TaskStatus, item))
        elif stream == "scene":
            watch.scene(cast(SceneState, item))
        else:
            watch.robot(cast(RobotState, item))


async def _drain(subs: _Watched, order: StampOrder, watch: TrialWatch, timeout_s: float) -> None:
    """Queue every sample that came (waiting up to ``timeout_s`` for a task sample first) and feed ``watch``
    those the stamp order releases: each robot state measured against the scene of its instant, each scene
    against the grasp of its instant, however the streams interleaved on arrival."""
    if timeout_s > 0 and (first := await next_within(subs.task, timeout_s)) is not None:
        order.add("task", first.message.header.stamp_ns, first.message)
    streams: tuple[tuple[str, Subscription[Any]], ...] = (
        ("task", subs.task), ("scene", subs.scene), ("robot", subs.robot)
    )  # fmt: skip
    for name, sub in streams:
        while (got := sub.get_nowait()) is not None:
            order.add(name, got.message.header.stamp_ns, got.message)
    _feed(watch, order.ready())


async def _finish(subs: _Watched, order: StampOrder, watch: TrialWatch, end_ns: int, wait_s: float) -> None:
    """The trial's end at ``end_ns``: wait (at most ``wait_s`` of host time) until every stream reached it, so
    nothing stamped within the trial is still on its way, then feed ``watch`` the rest."""
    deadline = time.monotonic() + wait_s
    while any((order.newest(name) or -1) < end_ns for name in STREAMS) and time.monotonic() < deadline:
        await asyncio.sleep(0.02)
        await _drain(subs, order, watch, timeout_s=0.0)
    await _drain(subs, order, watch, timeout_s=0.0)
    _feed(watch, order.flush())


@dataclass
class Progress:
    """Counts and the ETA line (host time)."""

    total: int
    done: int = 0
    started: float = field(default_factory=time.monotonic)
    ran: int = 0

    def line(self, row: dict[str, Any]) -> str:
        self.done += 1
        self.ran += 1
        elapsed = time.monotonic() - self.started
        eta = elapsed / self.ran * (self.total - self.done)
        verdict = row["error"] if row.get("error") else " ".join(
            w for w, ok in (("pick", row.get("picked")), ("place", row.get("placed"))) if ok
        ) or "no pick"  # fmt: skip
        return (f"[{self.done}/{self.total}] {row['key']}: {verdict} ({row.get('duration_s', 0):.1f} s cell, "
                f"{row['wall_s']:.1f} s host) ETA {eta / 60:.1f} min")  # fmt: skip


async def run_jobs(
    options: EvalOptions,
    jobs: list[Job],
    on_row: Callable[[dict[str, Any]], None],
    say: Callable[[str], None],
) -> list[float]:
    """Run ``jobs`` on ``options.parallel`` cells; ``on_row`` gets each result as it ends. Returns the
    real-time factors seen. Raises :class:`EvalError` if a cell does not start."""
    queue: asyncio.Queue[Job] = asyncio.Queue()
    for job in jobs:
        queue.put_nowait(job)
    workers = [Worker(options, i) for i in range(max(1, min(options.parallel, len(jobs))))]
    progress = Progress(total=len(jobs))

    async def drive(worker: Worker) -> None:
        while True:
            try:
                job = queue.get_nowait()
            except asyncio.QueueEmpty:
                return
            row = await worker.run(job)
            on_row(row)
            say(progress.line(row))

    try:
        await asyncio.gather(*(w.start() for w in workers))
        say(f"{len(workers)} cell(s) up; {len(jobs)} trial(s) to run")
        await asyncio.gather(*(drive(w) for w in workers))
    finally:
        for worker in workers:
            codes = await worker.stop()
            if any(code not in (0, -2) for code in codes.values()):
                log.warning("a service of an evaluation cell exited with an error", extra={"codes": codes})
    return [rtf for w in workers for rtf in w.rtf_samples]
