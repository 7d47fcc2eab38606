"""The robot service: bus wiring around the control loop.

Subscribes to the command topics and the policy's action chunks (event loop), hands them to the control
thread through its mailbox, and publishes from the control thread after every tick: ``robot.state`` (what was
actually applied), ``robot.chunk_request`` when the executor's queue runs low, and in the twin the camera device
streams, ``sim.scene`` and ``sim.task`` at their own rates on the simulated clock.
"""

from __future__ import annotations

import asyncio
import logging
from typing import Any, Protocol, runtime_checkable

import numpy as np

from vlacell.contracts.messages import (
    ActionChunk,
    CameraFrame,
    ChunkRequest,
    ClockTick,
    ControlAuthority,
    ControlMode,
    EpisodeEvent,
    EpisodeEventKind,
    EstopCommand,
    GripperCommand,
    JointCommand,
    ObjectPose,
    PixelFormat,
    PoseCommand,
    RobotInfo,
    RobotState,
    SceneState,
    TaskStatus,
    TwistCommand,
)
from vlacell.contracts.scenario import Scenario
from vlacell.contracts.topics import (
    CAMERA_DEVICE,
    CELL_CLOCK,
    EPISODE_EVENTS,
    POLICY_ACTIONS,
    ROBOT_CHUNK_REQUEST,
    ROBOT_ESTOP,
    ROBOT_GRIPPER,
    ROBOT_INFO,
    ROBOT_JOINT,
    ROBOT_POSE,
    ROBOT_STATE,
    ROBOT_TWIST,
    SIM_SCENE,
    SIM_TASK,
)
from vlacell.core.bus import Publisher
from vlacell.core.clock import SYSTEM_CLOCK, Clock
from vlacell.core.logs import RateLimitedLog
from vlacell.core.metrics import Histogram, Metric
from vlacell.core.runtime import Check, Service, ServiceRuntime
from vlacell.core.settings import ClockSource
from vlacell.robot import safety
from vlacell.robot.backends.base import RobotBackend, make_backend
from vlacell.robot.control import ControlLoop, Tick
from vlacell.robot.executor import ActionExecutor
from vlacell.robot.settings import RobotSettings

log = logging.getLogger(__name__)


def next_due_ns(due_ns: int | None, now_ns: int, period_ns: int) -> int:
    """When a periodic stream of the twin (a camera, the scene) is next due, having just been sent at ``now_ns``
    for its time ``due_ns`` (None: the first, or an out-of-schedule send): one period after ``due_ns``, so the
    control ticks' grid (8 ms) does not stretch the period (``now + period`` made 33.3 ms into 40, 30 Hz into
    25); one period after now when the stream fell a whole period behind (no burst to catch up)."""
    nxt = (now_ns if due_ns is None else due_ns) + period_ns
    return nxt if nxt > now_ns else now_ns + period_ns


@runtime_checkable
class SimulatedCell(Protocol):
    """What a simulated backend offers beyond :class:`RobotBackend` (the MuJoCo twin)."""

    camera_names: tuple[str, ...]

    def render(self, camera: str) -> np.ndarray[Any, Any]: ...

    def scene_objects(self) -> list[ObjectPose]: ...

    def task_signals(self) -> tuple[dict[str, bool], dict[str, bool]]: ...

    def reset_scenario(self, scenario: Scenario | None) -> Scenario: ...

    @property
    def scenario(self) -> Scenario: ...

    @property
    def scenario_seed(self) -> int | None: ...


#: a twin holding its time re-sends its state, cameras and scene this often (host ns)
HOLD_REFRESH_NS = 100_000_000
#: this many chunks in a row with every step past on arrival make the robot unready (until one is queued)
UNUSABLE_CHUNKS_UNREADY = 3
#: how long a refused pose or joint target's reason stays in robot.state's safety_reasons (host ns)
REFUSAL_SHOWN_NS = 2_000_000_000
#: host seconds between two ``robot.info`` announcements
INFO_PERIOD_S = 1.0


class RealTimeFactor:
    """Simulated seconds per host second over the last second or more (control thread only)."""

    WINDOW_NS = 1_000_000_000

    def __init__(self) -> None:
        self._base: tuple[int, int] | None = None  # (simulated ns, host ns) at the window's start
        self.value = 0.0
        self._below_since_ns: int | None = None
        self._host_ns = 0

    def add(self, sim_ns: int, host_ns: int) -> float:
        """A tick at simulated ``sim_ns`` and host ``host_ns``; returns the current factor."""
        self._host_ns = host_ns
        if self._base is None:
            self._base = (sim_ns, host_ns)
            return self.value
        sim0, host0 = self._base
        if host_ns - host0 >= self.WINDOW_NS:
            self.value = max(0.0, (sim_ns - sim0) / (host_ns - host0))
            self._base = (sim_ns, host_ns)
            if self.value < 0.95:
                self._below_since_ns = host_ns if self._below_since_ns is None else self._below_since_ns
            else:
                self._below_since_ns = None
        return self.value

    @property
    def below_real_time_s(self) -> float:
        """How long (host seconds) the factor has stayed below 0.95."""
        since = self._below_since_ns
        return 0.0 if since is None else (self._host_ns - since) / 1e9


def _vec3(a: Any) -> tuple[float, float, float]:
    return (float(a[0]), float(a[1]), float(a[2]))


class RobotService(Service):
    """See the module docstring. ``backend`` may be injected (tests); by default it is built from settings."""

    name = "robot"

    def __init__(
        self,
        settings: RobotSettings,
        backend: RobotBackend | None = None,
        *,
        host_clock: Clock = SYSTEM_CLOCK,
    ) -> None:
        """``host_clock``: the host's time, for pacing the twin to wall time and the control loop's liveness
        (the cell's time is the backend's: the twin's simulated clock, or the controller's)."""
        self.settings = settings
        self._host_clock = host_clock
        self.backend = backend if backend is not None else make_backend(settings.backend)
        self.executor = ActionExecutor(
            settings.merge_strategy, settings.chunk_request_threshold, settings.ensemble_coefficient
        )
        self.loop: ControlLoop | None = None
        self.latest: RobotState | None = None
        self._pubs: dict[str, Publisher[Any]] = {}
        self._camera_pubs: dict[str, Publisher[CameraFrame]] = {}
        self._next_camera_ns: dict[str, int] = {}
        self._next_scene_ns = 0
        self._last_request_ns = 0
        self._last_chunk_seen = 0
        self.chunks_received = 0
        #: the robot's stages of the latency chain (ms on the cell's clock): chunk published -> received (on
        #: receipt), received -> its first step applied and capture -> first step applied (that tick)
        self.stages = Histogram("vlacell_robot_stage_ms", "the robot's stages of the latency chain (ms)")
        self._last_applied_observation_ns: int | None = None  # control thread: the chunk of the last step
        self.frames_published = 0
        self.episode_resets = 0
        self.stale_chunks = 0  # chunks refused because computed from frames older than the last scene reset
        self.chunks_refused: dict[str, int] = {}  # reason -> chunks (or steps) refused
        self._refuse_log = RateLimitedLog(log)
        self.episode_id: str | None = None
        self.owner_losses = 0  # episodes ended because the recorder (or the policy) vanished
        self._episode_owner = ""  # the service that started the running episode (the recorder)
        self._chunk_owner = ""  # the service whose chunk runs (the policy)
        self._fresh_after_ns: int | None = None
        self._awaiting_chunk = False  # a chunk request went out and no chunk was accepted since
        #: exact lockstep: the stamp of the standing request (the instant the twin holds for its answer)
        self._exact_request_ns: int | None = None
        self._last_request_host_ns = 0
        self._held_refresh_ns = 0
        self._rtf = RealTimeFactor()
        self._rtf_warn = RateLimitedLog(log, interval_s=30.0)
        self.unusable_in_a_row = 0  # chunks whose every step was past on arrival, in a row
        self.last_unusable = ""
        self.authority = settings.authority
        self.commands_refused: dict[str, int] = {}  # command kind -> refused (another authority has the arm)
        self.targets_refused: dict[
            str, int
        ] = {}  # pose / joint -> targets refused for lying outside the limits
        self._command_log = RateLimitedLog(log)
        # the last refused target's reason and until when (host ns) it is shown in robot.state's safety_reasons;
        # written on the event loop, read on the control thread (one tuple assignment: atomic)
        self._refusal: tuple[str, int] | None = None

    @property
    def exact(self) -> bool:
        """Exact lockstep: every request holds the cell's time until its answer (``lockstep_exact``)."""
        return self.settings.lockstep and self.settings.lockstep_exact

    @property
    def sim(self) -> SimulatedCell | None:
        """The twin's extras, or None on a real robot."""
        return self.backend if isinstance(self.backend, SimulatedCell) else None

    async def start(self, runtime: ServiceRuntime) -> None:
        bus = runtime.bus
        if self.settings.clock is ClockSource.CELL and not isinstance(self.backend, SimulatedCell):
            raise RuntimeError(
                "clock=cell makes the twin's simulated time the cell's; a real robot runs on the host's clock "
                "(set clock=system)"
            )
        await asyncio.to_thread(self.backend.connect)
        self._pubs = {
            "state": bus.publisher(ROBOT_STATE),
            "request": bus.publisher(ROBOT_CHUNK_REQUEST),
            "info": bus.publisher(ROBOT_INFO),
        }
        if self.sim is not None:
            self._pubs["clock"] = bus.publisher(CELL_CLOCK)
            self._pubs["scene"] = bus.publisher(SIM_SCENE)
            self._pubs["task"] = bus.publisher(SIM_TASK)
            unknown = set(self.settings.camera_rates_hz) - set(self.sim.camera_names)
            if unknown:
                raise ValueError(f"camera_rates_hz names unknown cameras {sorted(unknown)} "
                                 f"(the twin has {', '.join(self.sim.camera_names)})")  # fmt: skip
            if self.settings.publish_cameras:
                self._camera_pubs = {
                    name: bus.publisher(CAMERA_DEVICE, camera=name) for name in self.sim.camera_names
                }
        self.loop = ControlLoop(
            self.backend,
            self.settings.limits,
            self.executor,
            self.settings.action_mapping,
            self._on_tick,
            action_names=self.settings.action_names,
            realtime=self.settings.realtime or self.settings.lockstep,  # lockstep: paced while idle
            clock=self._host_clock,
            gate=self._lockstep_hold if self.settings.lockstep else None,
            on_hold=self._publish_paused,
            gate_timeout_s=self.settings.lockstep_timeout_s,
        )
        self.loop.start()
        runtime.consume(bus.subscribe(ROBOT_TWIST), self._on_twist, "consume-robot.twist")
        runtime.consume(bus.subscribe(ROBOT_POSE), self._on_pose, "consume-robot.pose")
        runtime.consume(bus.subscribe(ROBOT_JOINT), self._on_joint, "consume-robot.joint")
        runtime.consume(bus.subscribe(ROBOT_GRIPPER), self._on_gripper, "consume-robot.gripper")
        runtime.consume(bus.subscribe(POLICY_ACTIONS), self._on_chunk, "consume-policy.actions")
        runtime.consume(bus.subscribe(EPISODE_EVENTS), self._on_episode, "episode-events")
        # E-stop on the bus: handled on the delivery thread, straight into the mailbox (never queued behind
        # other commands or the event loop's backlog).
        bus.subscribe(ROBOT_ESTOP, callback=lambda received: self._on_estop(received.message))
        self._bus = bus
        runtime.spawn(self._watch_liveness(), "liveness")
        runtime.spawn(self._announce(), "robot-info")

    async def stop(self) -> None:
        if self.loop is not None:
            await asyncio.to_thread(self.loop.stop)  # the control thread closes the backend as it exits
        else:
            await asyncio.to_thread(self.backend.close)

    # -- commands (event loop) -------------------------------------------------------------------------

    def _box(self) -> Any:
        assert self.loop is not None
        return self.loop.mailbox

    def set_authority(self, authority: ControlAuthority) -> bool:
        """Hand the arm to ``authority`` (event loop). The arm holds first: queued chunk steps and teleop targets
        are dropped, so nothing the previous authority sent moves it afterwards. Returns whether it changed."""
        if authority is self.authority:
            return False
        dropped = self._hold()
        previous, self.authority = self.authority, authority
        log.warning(f"authority: {previous} -> {authority}", extra={"steps_dropped": dropped})
        if authority is ControlAuthority.POLICY and self.episode_id is not None:
            self._fresh_after_ns = (
                self.latest.header.stamp_ns if self.latest is not None else 0
            )  # ask at once
        return True

    def _teleop_allowed(self, kind: str) -> bool:
        """Whether a ``kind`` command (twist, pose, joint, gripper) may move the arm now; counted if not."""
        if self.authority is ControlAuthority.TELEOP:
            return True
        self.commands_refused[kind] = self.commands_refused.get(kind, 0) + 1
        self._command_log.warning(
            f"refuse:{kind}",
            f'{kind} command refused: the policy has the arm (POST /authority {{"authority": "teleop"}} takes it)',
            kind=kind,
        )
        return False

    def _on_twist(self, cmd: TwistCommand) -> None:
        if not self._teleop_allowed("twist"):
            return
        self._fresh_after_ns = None  # teleop takes over: stop asking the policy
        box = self._box()
        with box.lock:
            box.twist = (
                np.array(cmd.linear_mps),
                np.array(cmd.angular_radps),
                cmd.gripper_position_m,
                cmd.timeout_ms,
            )

    def _refuse_target(self, kind: str, reason: str) -> None:
        """A pose or joint target outside the limits: refused (never clamped into motion), counted, logged, and
        its reason published in ``robot.state``'s ``safety_reasons`` for :data:`REFUSAL_SHOWN_NS`."""
        self.targets_refused[kind] = self.targets_refused.get(kind, 0) + 1
        self._refusal = (reason, self._host_clock.monotonic_ns() + REFUSAL_SHOWN_NS)
        self._command_log.warning(f"target:{kind}", reason, kind=kind)

    def _on_pose(self, cmd: PoseCommand) -> None:
        if not self._teleop_allowed("pose"):
            return
        if (problem := safety.pose_target_problem(cmd.position_m, self.settings.limits)) is not None:
            self._refuse_target("pose", problem)
            return
        self._fresh_after_ns = None  # teleop takes over: stop asking the policy
        box = self._box()
        with box.lock:
            box.pose = (np.array(cmd.position_m), np.array(cmd.orientation_xyzw), cmd.max_linear_speed_mps,
                        cmd.max_angular_speed_radps)  # fmt: skip

    def _on_joint(self, cmd: JointCommand) -> None:
        if not self._teleop_allowed("joint"):
            return
        if (problem := safety.joint_target_problem(cmd.positions_rad, self.settings.limits)) is not None:
            self._refuse_target("joint", problem)
            return
        self._fresh_after_ns = None  # teleop takes over: stop asking the policy
        box = self._box()
        with box.lock:
            box.joint = (np.array(cmd.positions_rad), cmd.max_joint_speed_radps)

    def _on_gripper(self, cmd: GripperCommand) -> None:
        if not self._teleop_allowed("gripper"):
            return
        box = self._box()
        with box.lock:
            box.gripper = cmd.position_m

    async def _on_episode(self, event: EpisodeEvent) -> None:
        """Hold on every episode start and stop; on a start with a scenario, reset the twin's scene to it.

        A scenario the twin refuses (or a real robot asked for one) is logged as an error and the episode runs
        on the current scene: the recorder validated the body's shape, the twin validates its content."""
        box = self._box()
        # Emptied here, on the loop, in order with the chunks it adds: a chunk of the new episode that follows
        # is kept (the control thread only drops the teleop targets).
        dropped = self.executor.clear()
        with box.lock:
            box.chunk_mode = False
            box.hold = True
        log.info("episode event: holding", extra={"episode": event.episode_id, "kind": str(event.kind),
                                                  "steps_dropped": dropped})  # fmt: skip
        self._fresh_after_ns = None
        self._exact_request_ns = None
        self.episode_id = event.episode_id if event.kind is EpisodeEventKind.STARTED else None
        self._episode_owner = event.header.source
        if self.settings.lockstep and self.loop is not None:
            # lockstep: as fast as the cores allow inside an episode, paced to wall time between episodes
            self.loop.set_realtime(event.kind is not EpisodeEventKind.STARTED)
        if event.kind is EpisodeEventKind.STARTED:
            self._publish_info()  # first in the episode's recording
        sim = self.sim
        resets = event.kind is EpisodeEventKind.STARTED and event.scenario is not None and sim is not None
        if (
            event.kind is EpisodeEventKind.STARTED
            and self.authority is ControlAuthority.POLICY
            and not (resets and self.exact)
        ):
            # Ask the policy at once, and take only chunks computed from observations of this episode (a chunk
            # that raced ahead of this event was refused: the request makes the policy answer again). Exact
            # lockstep asks on the tick of the reset instead, so the first observation is the same every time.
            self._fresh_after_ns = self.latest.header.stamp_ns if self.latest is not None else 0
        if event.kind is not EpisodeEventKind.STARTED or event.scenario is None:
            return
        if sim is None:
            log.error(
                "episode asks for a scenario but this robot is not the twin",
                extra={"episode": event.episode_id},
            )
            return
        try:
            scenario = event.scenario.resolve()

            def reset(backend: RobotBackend) -> int:
                """Control thread: reset the scene; the backend's clock right after it (ns). The cameras and the
                scene are published on the tick that follows (not when their period comes round): a policy (and a
                twin holding its time for it) must not wait on frames of the old scene."""
                sim.reset_scenario(scenario)
                self._next_camera_ns.clear()
                self._next_scene_ns = 0
                stamp_ns = backend.read_state().stamp_ns
                if self.exact and self.authority is ControlAuthority.POLICY:
                    # here, not on the event loop: the first request goes out on this very tick
                    self.executor.clear()
                    with box.lock:
                        box.chunk_mode = False
                    self._awaiting_chunk = False
                    self._exact_request_ns = None
                    self._last_request_ns = self._last_request_host_ns = -(1 << 62)
                    self._fresh_after_ns = stamp_ns
                return stamp_ns

            future = box.run_on_control_thread(reset)
            reset_stamp_ns = await asyncio.wait_for(asyncio.wrap_future(future), 10.0)
            if not self.exact:  # (exact lockstep did this on the control thread, at the reset's tick)
                # Chunks computed from frames of the old scene are refused; ask for one from the new scene.
                self.executor.clear()
                with box.lock:
                    box.chunk_mode = False
                self._fresh_after_ns = reset_stamp_ns
            self.episode_resets += 1
            log.info(
                "twin reset for the episode", extra={"episode": event.episode_id, "seed": sim.scenario_seed}
            )
        except (ValueError, TypeError, AttributeError, TimeoutError) as exc:
            log.error(
                "episode scenario refused", extra={"episode": event.episode_id, "error": str(exc)[:500]}
            )
            if self.exact and self.authority is ControlAuthority.POLICY and self._fresh_after_ns is None:
                # the episode runs on the current scene: ask the policy, as without a scenario
                self._fresh_after_ns = self.latest.header.stamp_ns if self.latest is not None else 0

    def _refuse(self, reason: str, detail: str, **fields: Any) -> None:
        self.chunks_refused[reason] = self.chunks_refused.get(reason, 0) + 1
        self._refuse_log.warning(f"refuse:{reason}", f"chunk refused: {detail}", reason=reason, **fields)

    def _cell_now_ns(self) -> int | None:
        """The cell's time now (ns), for stamping a chunk's arrival: the latest state's stamp, plus (when the twin
        or robot runs in real time and nothing holds the time) the host time since that tick, at most a control
        period. None before the first tick. Event loop."""
        latest, loop = self.latest, self.loop
        if latest is None or loop is None:
            return None
        stamp = latest.header.stamp_ns
        if not self.settings.realtime or self.settings.lockstep:
            return stamp  # the cell's time moves in ticks (or is held for the policy)
        elapsed = self._host_clock.monotonic_ns() - loop.last_tick_monotonic_ns
        return stamp + max(0, min(elapsed, round(self.backend.control_period_s * 1e9)))

    def _on_chunk(self, chunk: ActionChunk) -> None:
        received_ns = self._cell_now_ns()
        if self.authority is not ControlAuthority.POLICY:
            self._refuse(
                "teleop", "the operator has the arm (teleop authority); POST /authority gives it back"
            )
            return
        if self.episode_id is None and not self.settings.accept_chunks_outside_episodes:
            self._refuse("no_episode", "no episode is running (queued motion only ever belongs to one)")
            return
        fresh_after = self._fresh_after_ns
        if fresh_after is not None:
            if chunk.observation_stamp_ns < fresh_after:
                self.stale_chunks += 1
                log.info(
                    "chunk from before the scene reset refused",
                    extra={"observation_ns": chunk.observation_stamp_ns},
                )
                self._last_request_ns = self._last_request_host_ns = -(1 << 62)  # ask again on the next tick
                return
            self._fresh_after_ns = None
        if chunk.action_names != self.settings.action_names:
            self._refuse(
                "action_names", f"action names {chunk.action_names} are not {self.settings.action_names}"
            )
            return
        assert self.loop is not None
        # Steps are timed on the backend's clock (the twin's simulated time tracks wall time in realtime mode).
        now = self.latest.header.stamp_ns if self.latest is not None else chunk.observation_stamp_ns
        if self.exact:
            request_ns = self._exact_request_ns
            if request_ns is None:
                self._refuse("unrequested", "exact lockstep queues only the answer to the standing request")
                return
            if chunk.observation_stamp_ns < request_ns:
                self._refuse("before_request", "computed from an observation older than the request it answers",
                             observation_ns=chunk.observation_stamp_ns, request_ns=request_ns)  # fmt: skip
                return
            # the time is held at the request: queue the chunk as if it came the latency budget later
            now = request_ns + round(self.settings.lockstep_budget_ms * 1e6)
        horizon_ns = round(self.settings.max_queue_horizon_s * 1e9)
        within = chunk.target_stamps_ns <= now + horizon_ns
        if not bool(within[0]):
            self._refuse("horizon", f"its first step lies over {self.settings.max_queue_horizon_s:g} s ahead")
            return
        result = self.executor.add_chunk(
            chunk.target_stamps_ns[within],
            chunk.actions[within],
            chunk.observation_stamp_ns,
            now,
            received_ns=received_ns,
        )
        if not bool(within.all()):
            self._refuse("horizon", f"steps beyond {self.settings.max_queue_horizon_s:g} s dropped",
                         dropped=int((~within).sum()))  # fmt: skip
        self.chunks_received += 1
        if received_ns is not None:
            self.stages.observe((received_ns - chunk.header.stamp_ns) / 1e6, stage="chunk_to_received")
        if result.queued == 0:
            self.unusable_in_a_row += 1
            last_ms = (now - int(chunk.target_stamps_ns[-1])) / 1e6
            self.last_unusable = (f"every step of the chunk from {chunk.header.source} was in the past on arrival "
                                  f"(its last one {last_ms:.0f} ms ago): the policy is slower than its chunks are "
                                  "long")  # fmt: skip
            self._refuse("past", self.last_unusable, dropped=result.dropped_past)
            return
        self.unusable_in_a_row = 0
        if result.dropped_past:
            log.info("chunk steps already past dropped", extra={"dropped": result.dropped_past})
        self._awaiting_chunk = False
        self._exact_request_ns = None
        self._chunk_owner = chunk.header.source
        box = self._box()
        with box.lock:
            box.chunk_mode = True
        self.loop.wake()

    def _on_estop(self, command: EstopCommand) -> None:
        """Delivery thread: latch the e-stop now (the control thread applies it on its next tick)."""
        box = self._box()
        with box.lock:
            box.estop = f"bus: {command.reason} (from {command.header.source})"
        if self.loop is not None:
            self.loop.wake()

    def _publish_info(self) -> None:
        """``robot.info``: the backend and the action mapping this robot applies (event loop)."""
        pub = self._pubs["info"]
        pub.put(
            RobotInfo(
                header=pub.header(frame_id="base"),
                backend=self.settings.backend.type,
                action_mapping=self.settings.action_mapping,
                action_names=tuple(self.settings.action_names),
                control_period_s=self.backend.control_period_s,
                lockstep_exact=self.exact,
            )
        )

    async def _announce(self) -> None:
        """``robot.info`` every :data:`INFO_PERIOD_S` of host time (and at every episode start)."""
        while True:
            self._publish_info()
            await asyncio.sleep(INFO_PERIOD_S)

    async def _watch_liveness(self) -> None:
        """Queued motion needs its owners: hold when the episode owner (the recorder) vanishes mid-episode, or
        the policy vanishes while its chunk runs. Checked every ``liveness_period_ms``; the bound is that plus
        the time the network takes to withdraw a dead session's token (a closed TCP link: milliseconds)."""
        period_s = self.settings.liveness_period_ms / 1000
        while True:
            await asyncio.sleep(period_s)
            alive = self._bus.alive()
            loop = self.loop
            if loop is None:
                continue
            if self.episode_id is not None and not alive.get(self._episode_owner):
                self._lost(f"the episode owner ({self._episode_owner}) vanished mid-episode")
                self.episode_id = None
            elif loop.mode is ControlMode.CHUNK and self._chunk_owner and not alive.get(self._chunk_owner):
                self._lost(f"the chunk's publisher ({self._chunk_owner}) vanished while its chunk ran")

    def _hold(self) -> int:
        """Hold the arm (event loop): drop the queued chunk steps and teleop targets, stop asking the policy.
        Returns the chunk steps dropped."""
        dropped = self.executor.clear()
        box = self._box()
        with box.lock:
            box.chunk_mode = False
            box.hold = True
        self._fresh_after_ns = None
        self._awaiting_chunk = False
        self._exact_request_ns = None
        return dropped

    def _lost(self, why: str) -> None:
        self.owner_losses += 1
        dropped = self._hold()
        if self.settings.lockstep and self.loop is not None:
            self.loop.set_realtime(True)
        log.error(f"holding: {why}", extra={"steps_dropped": dropped})

    # -- lockstep (control thread) ---------------------------------------------------------------------

    def _lockstep_hold(self, now: int) -> bool:
        """Hold the cell's time at ``now``: the policy was asked for a chunk, none came, the queue has no step
        left, and ``lockstep_budget_ms`` of simulated time passed since the request (the latency the policy is
        granted). Exact lockstep: from the request's tick on, whatever is queued. A twin waiting for the first
        chunk of an episode holds too; an e-stop never waits."""
        loop = self.loop
        if loop is None or loop.estop_reason or not self._awaiting_chunk:
            return False
        if self._fresh_after_ns is None and loop.mode is not ControlMode.CHUNK:
            return False
        if self.exact:
            return self._exact_request_ns is not None and now >= self._exact_request_ns
        if self.executor.remaining_steps(now) > 0:
            return False
        return now >= self._last_request_ns + round(self.settings.lockstep_budget_ms * 1e6)

    def _publish_paused(self, now: int) -> None:
        """While the time is held: tell the cell (its clock is paused, not gone), and re-ask the policy when the
        request interval of host time passed without an answer."""
        pub = self._pubs.get("clock")
        if pub is not None:
            pub.put(ClockTick(header=pub.header(stamp_ns=now), real_time_factor=0.0, paused=True))
        host_now = self._host_clock.monotonic_ns()
        sim = self.sim
        if (
            sim is not None
            and self.latest is not None
            and host_now - self._held_refresh_ns >= HOLD_REFRESH_NS
        ):
            self._held_refresh_ns = host_now
            self._pubs["state"].put(self.latest)
            self._publish_twin(now, sim, force=True)
        if self._maybe_request_chunk(now) and self.exact and sim is not None:
            self._publish_twin(now, sim, force=True)  # a re-ask: the frames it is answered from, once more

    # -- publishing (control thread) -------------------------------------------------------------------

    def _shown_refusal(self) -> tuple[str, ...]:
        refusal = self._refusal
        if refusal is None:
            return ()
        if self._host_clock.monotonic_ns() > refusal[1]:
            self._refusal = None
            return ()
        return (refusal[0],)

    def _on_tick(self, tick: Tick) -> None:
        state, result = tick.state, tick.result
        pub = self._pubs["state"]
        msg = RobotState(
            header=pub.header(stamp_ns=state.stamp_ns, frame_id="base"),
            joint_positions_rad=tuple(float(v) for v in state.joint_positions_rad),
            joint_velocities_radps=tuple(float(v) for v in state.joint_velocities_radps),
            tcp_position_m=_vec3(state.tcp_position_m),
            tcp_orientation_xyzw=tuple(float(v) for v in state.tcp_orientation_xyzw),
            tcp_linear_mps=_vec3(state.tcp_linear_mps),
            tcp_angular_radps=_vec3(state.tcp_angular_radps),
            gripper_position_m=max(0.0, float(state.gripper_position_m)),
            mode=tick.mode,
            applied_linear_mps=_vec3(result.twist.linear_mps),
            applied_angular_radps=_vec3(result.twist.angular_radps),
            applied_gripper_position_m=result.gripper_position_m,
            estop_latched=result.state.estop_reason is not None,
            protective_stop=state.protective_stop,
            safety_reasons=tick.extra_reasons + result.reasons + self._shown_refusal(),
            applied_observation_stamp_ns=tick.observation_stamp_ns,
            applied_chunk_received_ns=tick.chunk_received_ns,
            authority=self.authority,
        )
        pub.put(msg)
        self.latest = msg
        observation_ns = tick.observation_stamp_ns
        if observation_ns is not None and observation_ns != self._last_applied_observation_ns:
            self._last_applied_observation_ns = observation_ns  # a chunk's first step applied this tick
            self.stages.observe((state.stamp_ns - observation_ns) / 1e6, stage="capture_to_applied")
            if tick.chunk_received_ns is not None:
                self.stages.observe(
                    (state.stamp_ns - tick.chunk_received_ns) / 1e6, stage="received_to_applied"
                )
        now = state.stamp_ns
        rtf = self._rtf.add(now, self._host_clock.monotonic_ns())
        clock_pub = self._pubs.get("clock")
        if clock_pub is not None:
            clock_pub.put(ClockTick(header=clock_pub.header(stamp_ns=now), real_time_factor=rtf))
            if self.settings.realtime and self._rtf.below_real_time_s > 5.0:
                self._rtf_warn.warning("rtf", "the twin runs below real time: the cell's time is its simulated "
                                       "time, so behaviour is unchanged, but episodes take longer",
                                       real_time_factor=round(rtf, 2))  # fmt: skip
        requested = self._maybe_request_chunk(now)
        sim = self.sim
        if sim is None:
            return
        # exact lockstep: the cameras at the request's instant, the observation its answer is computed from
        self._publish_twin(now, sim, force=requested and self.exact)

    def _publish_twin(self, now: int, sim: SimulatedCell, *, force: bool) -> None:
        """Control thread: the twin's cameras, scene and task signals at ``now``: each when its period came round,
        or all of them with ``force`` (a twin holding its time re-sends them: a stream may drop a message, and a
        frame lost just before the hold would leave the policy without a fresh one)."""
        for name, cam_pub in self._camera_pubs.items():
            due = self._next_camera_ns.get(name)
            if force or due is None or now >= due:
                rate = self.settings.camera_rates_hz.get(name, self.settings.camera_rate_hz)
                self._next_camera_ns[name] = next_due_ns(None if force else due, now, round(1e9 / rate))
                pixels = sim.render(name)
                height, width = pixels.shape[:2]
                cam_pub.put(CameraFrame(header=cam_pub.header(stamp_ns=now, frame_id=name), camera=name,
                                        width_px=width, height_px=height, pixel_format=PixelFormat.RGB8,
                                        pixels=pixels))  # fmt: skip
                self.frames_published += 1
        if force or now >= self._next_scene_ns:
            due = self._next_scene_ns or None
            self._next_scene_ns = next_due_ns(
                None if force else due, now, round(1e9 / self.settings.scene_rate_hz)
            )
            scene_pub, task_pub = self._pubs["scene"], self._pubs["task"]
            scene_pub.put(SceneState(header=scene_pub.header(stamp_ns=now, frame_id="base"),
                                     objects=tuple(sim.scene_objects()),
                                     scenario_seed=sim.scenario_seed))  # fmt: skip
            grasped, in_box = sim.task_signals()
            task_pub.put(TaskStatus(header=task_pub.header(stamp_ns=now), grasped=grasped, in_box=in_box))

    def _maybe_request_chunk(self, now: int) -> bool:
        """Control thread: ask the policy for a chunk when the queue ran low (or a reset wants a fresh one), at
        most once per request interval of simulated or host time. Whether a request went out."""
        assert self.loop is not None
        waiting_fresh = self._fresh_after_ns is not None  # after a reset: ask until a post-reset chunk came
        if not waiting_fresh and (self.loop.mode.value != "chunk" or not self.executor.needs_chunk(now)):
            return False
        new_chunk = self.chunks_received != self._last_chunk_seen
        interval_ns = self.settings.chunk_request_interval_ms * 1_000_000
        host_now = self._host_clock.monotonic_ns()
        # Re-ask after the interval of simulated time, or of host time: a twin holding its time for a chunk
        # must re-ask a request that went unanswered (a refused chunk, a lost request) or it would wait forever.
        if (
            not new_chunk
            and now - self._last_request_ns < interval_ns
            and host_now - self._last_request_host_ns < interval_ns
        ):
            return False
        self._last_chunk_seen = self.chunks_received
        self._last_request_ns = now
        self._last_request_host_ns = host_now
        self._awaiting_chunk = True
        if self.exact:
            self._exact_request_ns = now
        pub = self._pubs["request"]
        pub.put(ChunkRequest(header=pub.header(stamp_ns=now), remaining_steps=self.executor.remaining_steps(now),
                             remaining_s=self.executor.remaining_s(now),
                             last_chunk_stamp_ns=self.executor.current_chunk_stamp_ns(),
                             observe_at_stamp=self.exact))  # fmt: skip
        return True

    # -- health ---------------------------------------------------------------------------------------

    def checks(self, now_monotonic_ns: int) -> list[Check]:
        loop = self.loop
        if loop is None:
            return [Check("control", False, "not started")]
        if loop.error:
            return [Check("control", False, loop.error)]
        period_ns = self.backend.control_period_s * 1e9
        age_ns = self._host_clock.monotonic_ns() - loop.last_tick_monotonic_ns  # host time: thread liveness
        fresh = loop.ticks > 0 and age_ns < self.settings.tick_stale_periods * max(period_ns, 1e6)
        checks = [Check("control", fresh, f"{loop.ticks} ticks, last {age_ns / 1e6:.0f} ms ago")]
        estop = loop.estop_reason
        checks.append(Check("estop", estop is None, f"latched: {estop}" if estop else "clear"))
        if self.unusable_in_a_row >= UNUSABLE_CHUNKS_UNREADY:
            checks.append(
                Check("chunks usable", False, f"{self.unusable_in_a_row} in a row: {self.last_unusable}")
            )
        return checks

    def metrics(self) -> list[Metric]:
        ticks = Metric("vlacell_robot_ticks_total", "counter", "control ticks run")
        chunks = Metric("vlacell_robot_chunks_total", "counter", "action chunks received")
        late = Metric(
            "vlacell_robot_steps_dropped_total", "counter", "chunk steps whose time passed unapplied"
        )
        frames = Metric("vlacell_robot_frames_total", "counter", "twin camera frames published")
        chunk_ticks = Metric("vlacell_robot_chunk_ticks_total", "counter", "control ticks in chunk mode")
        starved = Metric(
            "vlacell_robot_starved_ticks_total", "counter", "chunk-mode ticks with no action step due"
        )
        applied = Metric("vlacell_robot_steps_applied_total", "counter", "chunk steps that became current")
        rtf = Metric("vlacell_robot_real_time_factor", "gauge", "simulated seconds per wall second (twin)")
        held = Metric(
            "vlacell_robot_lockstep_held_seconds_total",
            "counter",
            "host seconds the twin held time for the policy",
        )
        held_out = Metric(
            "vlacell_robot_lockstep_timeouts_total",
            "counter",
            "lockstep holds ended by the timeout, not a chunk",
        )
        rtf.add(self._rtf.value)
        held.add(self.loop.held_ns / 1e9 if self.loop else 0.0)
        held_out.add(self.loop.gate_timeouts if self.loop else 0)
        ticks.add(self.loop.ticks if self.loop else 0)
        chunk_ticks.add(self.loop.chunk_ticks if self.loop else 0)
        starved.add(self.loop.starved_ticks if self.loop else 0)
        applied.add(self.executor.applied)
        chunks.add(self.chunks_received)
        late.add(self.executor.dropped_late)
        frames.add(self.frames_published)
        refused = Metric(
            "vlacell_robot_chunks_refused_total", "counter", "chunks (or their steps) refused, by reason"
        )
        for reason, count in sorted(self.chunks_refused.items()):
            refused.add(count, reason=reason)
        lost = Metric(
            "vlacell_robot_owner_losses_total", "counter", "holds because the recorder or policy vanished"
        )
        lost.add(self.owner_losses)
        commands = Metric(
            "vlacell_robot_commands_refused_total",
            "counter",
            "twist, pose, joint and gripper commands refused because the policy has the arm, by kind",
        )
        for kind, count in sorted(self.commands_refused.items()):
            commands.add(count, kind=kind)
        targets = Metric(
            "vlacell_robot_targets_refused_total",
            "counter",
            "pose and joint targets outside the limits, by kind",
        )
        for kind, count in sorted(self.targets_refused.items()):
            targets.add(count, kind=kind)
        authority = Metric("vlacell_robot_authority", "gauge", "1 for who has the arm now (policy, teleop)")
        for who in ControlAuthority:
            authority.add(1 if who is self.authority else 0, authority=str(who))
        return [
            commands,
            targets,
            authority,
            ticks,
            chunks,
            late,
            frames,
            chunk_ticks,
            starved,
            applied,
            rtf,
            held,
            held_out,
            refused,
            lost,
            self.stages.metric(),
        ]
