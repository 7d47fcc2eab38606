"""The control loop: one dedicated thread that owns the backend and runs every tick, in this order:

read state -> choose the request from the active mode -> safety layer (always last) -> backend -> publish.

Command sources (teleop twists, pose and joint targets, gripper targets, policy chunks via the executor, e-stop
and twin resets) reach the loop through :class:`Mailbox`, which is thread-safe; everything else here runs on
the control thread only. Time is the backend's clock (``BackendState.stamp_ns``: simulated time in the twin,
the controller's in a real cell); with ``realtime`` the loop paces itself so that clock tracks wall time.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vlacell.contracts.messages import ControlMode
from vlacell.contracts.reference import ActionMapping, map_action
from vlacell.core.clock import SYSTEM_CLOCK, Clock
from vlacell.robot import modes, safety
from vlacell.robot.backends.base import BackendError, BackendState, RobotBackend
from vlacell.robot.executor import ActionExecutor, Step

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ModeGains:
    """Gains of the pose and joint target laws, and when a target counts as reached."""

    pose_gain_per_s: float = 2.0
    joint_gain_per_s: float = 2.0
    pose_tolerance_m: float = 0.001
    pose_tolerance_rad: float = 0.01
    joint_tolerance_rad: float = 0.005


@dataclass
class Mailbox:
    """Thread-safe hand-over of commands from the event loop to the control thread (latest wins per kind)."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    twist: tuple[np.ndarray[Any, Any], np.ndarray[Any, Any], float | None, int] | None = (
        None  # lin, ang, grip, ms
    )
    pose: tuple[np.ndarray[Any, Any], np.ndarray[Any, Any], float, float] | None = None
    joint: tuple[np.ndarray[Any, Any], float] | None = None
    gripper: float | None = None
    chunk_mode: bool = False
    estop: str | None = None
    estop_reset: bool = False
    hold: bool = False  # drop every teleop / pose / joint target and hold still (episode start / stop)
    calls: list[tuple[Callable[[RobotBackend], Any], Future[Any]]] = field(default_factory=list)

    def run_on_control_thread[T](self, fn: Callable[[RobotBackend], T]) -> Future[T]:
        """Run ``fn(backend)`` at the start of the next tick (e.g. a twin reset); the future gets its result."""
        future: Future[T] = Future()
        with self.lock:
            self.calls.append((fn, future))
        return future


@dataclass
class _TwistHold:
    """A teleop twist being held: its age counts from the first tick that applies it."""

    linear: np.ndarray[Any, Any]
    angular: np.ndarray[Any, Any]
    timeout_ns: int
    started_ns: int | None = None


@dataclass(frozen=True)
class Tick:
    """What one tick measured, requested and applied (handed to the publisher callback)."""

    state: BackendState
    mode: ControlMode
    result: safety.SafetyResult
    extra_reasons: tuple[str, ...]
    #: observation stamp (ns) of the policy chunk whose step was applied this tick; None outside chunk steps
    observation_stamp_ns: int | None = None
    #: when the robot service received that chunk (ns, the cell's clock); None outside chunk steps or unknown
    chunk_received_ns: int | None = None


class ControlLoop:
    """Runs the control thread. ``on_tick`` is called on that thread after every tick (publishing). The thread
    owns the backend from :meth:`start` on: when it exits it holds the arm and closes the backend."""

    def __init__(
        self,
        backend: RobotBackend,
        limits: safety.SafetyLimits,
        executor: ActionExecutor,
        mapping: ActionMapping,
        on_tick: Callable[[Tick], None],
        *,
        action_names: tuple[str, ...],
        gains: ModeGains = ModeGains(),
        realtime: bool = True,
        clock: Clock = SYSTEM_CLOCK,
        gate: Callable[[int], bool] | None = None,
        on_hold: Callable[[int], None] | None = None,
        gate_timeout_s: float = 30.0,
    ) -> None:
        """``clock``: the host's clock (pacing in ``realtime`` mode, liveness). ``gate(now_ns)``: lockstep; while
        it answers True after a tick, the simulation is not stepped (the cell's time stands still) until it
        answers False, a command arrives, :meth:`wake` is called, or ``gate_timeout_s`` of host time passed;
        ``on_hold(now_ns)`` is called every 10 ms of host time meanwhile (the service publishes a paused
        clock)."""
        self.backend = backend
        self._clock = clock
        self._gate = gate
        self._on_hold = on_hold
        self._gate_timeout_s = gate_timeout_s
        self._woken = threading.Event()
        self.held_ns = 0  # host time spent holding the cell's time for the gate
        self.gate_timeouts = 0
        self.limits = limits
        self.executor = executor
        self.mapping = mapping
        self.mailbox = Mailbox()
        self._on_tick = on_tick
        self._action_names = action_names
        self._gains = gains
        self._realtime = realtime
        self._safety = safety.SafetyState.initial()
        self._mode = ControlMode.IDLE
        self._twist_cmd: _TwistHold | None = None
        self._pose: tuple[np.ndarray[Any, Any], np.ndarray[Any, Any], float, float] | None = None
        self._joint: tuple[np.ndarray[Any, Any], float] | None = None
        self._gripper_target: float | None = None
        self._gripper_sent: float | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.ticks = 0
        self.chunk_ticks = 0  # ticks in chunk mode (policy in control)
        self.starved_ticks = 0  # of those, ticks whose executor queue had no valid step (the arm ramps down)
        self._step: Step | None = None  # the chunk step applied this tick
        self.last_tick_monotonic_ns = 0
        self.error: str | None = None

    @property
    def mode(self) -> ControlMode:
        return self._mode

    @property
    def estop_reason(self) -> str | None:
        return self._safety.estop_reason

    def start(self) -> None:
        """Start the control thread (the backend must be connected)."""
        self._thread = threading.Thread(target=self._run, name="robot-control", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 1.0) -> None:
        """Stop the thread after its current tick; it holds the arm and closes the backend. Idempotent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.error("control thread did not stop in time", extra={"timeout_s": timeout_s})
        self._thread = None

    def set_realtime(self, realtime: bool) -> None:
        """Any thread: pace the backend's clock to wall time (True) or run as fast as it goes (False) from the
        next tick on (the pacing starts afresh from then)."""
        self._realtime = realtime

    def _run(self) -> None:
        wall0 = self._clock.monotonic_ns()
        stamp0: int | None = None
        try:
            while not self._stop.is_set():
                state = self.tick()
                if self._gate is not None:
                    self._hold(state.stamp_ns)
                self.backend.wait_cycle()
                if not self._realtime:
                    stamp0 = None
                    continue
                if stamp0 is None:
                    stamp0, wall0 = state.stamp_ns, self._clock.monotonic_ns()
                ahead_s = (state.stamp_ns - stamp0 - (self._clock.monotonic_ns() - wall0)) / 1e9
                if ahead_s > 0:
                    time.sleep(ahead_s)
        except BackendError as exc:
            self.error = f"backend failed: {exc}"
            log.exception("control loop stopped: backend failed")
        except Exception as exc:
            self.error = f"control loop crashed: {type(exc).__name__}: {exc}"
            log.exception("control loop crashed")
        finally:
            try:
                self.backend.hold()
            except BackendError:
                log.exception("could not hold the arm while stopping")
            finally:
                # The backend's resources can be thread-bound (the twin's OpenGL contexts): close it here.
                self.backend.close()

    def wake(self) -> None:
        """Any thread: re-ask the gate now (a chunk arrived)."""
        self._woken.set()

    def _hold(self, now_ns: int) -> None:
        """Control thread: keep the simulation at ``now_ns`` while the gate asks for it (see ``__init__``)."""
        assert self._gate is not None
        start = self._clock.monotonic_ns()
        deadline = start + round(self._gate_timeout_s * 1e9)
        while self._gate(now_ns) and not self._stop.is_set():
            with self.mailbox.lock:  # a command (e-stop first) is handled by the next tick, without delay
                box = self.mailbox
                if (
                    box.estop
                    or box.estop_reset
                    or box.twist
                    or box.pose
                    or box.joint
                    or box.calls
                    or box.hold
                ):
                    break
            if self._clock.monotonic_ns() >= deadline:
                self.gate_timeouts += 1
                log.error("lockstep: the policy did not answer in time; the simulation goes on",
                          extra={"timeout_s": self._gate_timeout_s})  # fmt: skip
                break
            if self._on_hold is not None:
                self._on_hold(now_ns)
            self._woken.wait(0.01)
            self._woken.clear()
        self.held_ns += self._clock.monotonic_ns() - start

    # -- one tick -------------------------------------------------------------------------------------

    def tick(self) -> BackendState:
        """Run one control tick on the calling thread (the control thread, or a test). Returns the state."""
        self._drain_mailbox()
        state = self.backend.read_state()
        now = state.stamp_ns
        self._step = None
        request, extra = self._request(state, now)
        snapshot = safety.RobotSnapshot(
            tcp_position_m=state.tcp_position_m,
            joint_positions_rad=state.joint_positions_rad,
            jacobian=state.jacobian,
            protective_stop=state.protective_stop,
        )
        result = safety.step(request, snapshot, self._safety, self.limits, now, self.backend.control_period_s)
        self._safety = result.state
        self.backend.command_twist(result.twist.linear_mps, result.twist.angular_radps)
        if result.gripper_position_m is not None and result.gripper_position_m != self._gripper_sent:
            self.backend.command_gripper(result.gripper_position_m)
            self._gripper_sent = result.gripper_position_m
        mode = ControlMode.ESTOP if self._safety.estop_reason else self._mode
        self.ticks += 1
        self.last_tick_monotonic_ns = self._clock.monotonic_ns()
        step = self._step
        self._on_tick(Tick(state, mode, result, extra, step.chunk_stamp_ns if step is not None else None,
                           step.chunk_received_ns if step is not None else None))  # fmt: skip
        return state

    def _drain_mailbox(self) -> None:
        box = self.mailbox
        with box.lock:
            calls, box.calls = box.calls, []
            twist, box.twist = box.twist, None
            pose, box.pose = box.pose, None
            joint, box.joint = box.joint, None
            gripper, box.gripper = box.gripper, None
            estop, box.estop = box.estop, None
            reset, box.estop_reset = box.estop_reset, False
            hold, box.hold = box.hold, False
            chunk_mode = box.chunk_mode
        for fn, future in calls:
            try:
                future.set_result(fn(self.backend))
            except Exception as exc:
                log.exception("control-thread call failed")
                future.set_exception(exc)
        if estop is not None:
            self._safety = safety.trigger_estop(self._safety, estop)
            self._clear_targets()
            log.warning("e-stop latched", extra={"reason": estop})
        if reset:
            self._safety = safety.reset_estop(self._safety)
            self._clear_targets()  # after a reset the arm moves only on a command sent after it
            log.info("e-stop reset")
        if twist is not None:
            self._clear_targets()
            lin, ang, grip, timeout_ms = twist
            self._twist_cmd = _TwistHold(lin, ang, timeout_ms * 1_000_000)
            if grip is not None:
                self._gripper_target = grip
            self._mode = ControlMode.TWIST
        if pose is not None:
            self._clear_targets()
            self._pose = pose
            self._mode = ControlMode.POSE
        if joint is not None:
            self._clear_targets()
            self._joint = joint
            self._mode = ControlMode.JOINT
        if gripper is not None:
            self._gripper_target = gripper
        if hold:
            # After the commands of this tick: an episode start or stop wins over a teleop command that reached
            # the mailbox in the same tick (the event loop's tasks hand them over in no fixed order). The event
            # loop already emptied the executor, in order with the chunks it adds.
            self._twist_cmd = None
            self._pose = None
            self._joint = None
            self._mode = ControlMode.HOLD
        if chunk_mode and self._mode not in (ControlMode.TWIST, ControlMode.POSE, ControlMode.JOINT):
            self._mode = ControlMode.CHUNK

    def _clear_targets(self) -> None:
        self._twist_cmd = None
        self._pose = None
        self._joint = None
        dropped = self.executor.clear()
        with self.mailbox.lock:
            self.mailbox.chunk_mode = False
        if dropped:
            log.info("policy chunk preempted", extra={"steps_dropped": dropped})
        self._mode = ControlMode.HOLD

    def _request(self, state: BackendState, now: int) -> tuple[safety.Request | None, tuple[str, ...]]:
        """The request of the active mode at ``now``, and mode-level reasons (clipped actions)."""
        zero = np.zeros(3)
        grip = self._gripper_target
        if self._mode is ControlMode.TWIST and self._twist_cmd is not None:
            hold = self._twist_cmd
            if hold.started_ns is None:
                hold.started_ns = now  # first tick that sees it: the command's age counts from here
            if now - hold.started_ns <= hold.timeout_ns:
                return safety.Request(safety.Twist(hold.linear, hold.angular), grip, hold.started_ns), ()
            return None, ()  # the command expired: the watchdog ramps the arm down
        if self._mode is ControlMode.POSE and self._pose is not None:
            target_p, target_q, max_lin, max_ang = self._pose
            dist, angle = modes.pose_error(
                state.tcp_position_m, state.tcp_orientation_xyzw, target_p, target_q
            )
            if dist <= self._gains.pose_tolerance_m and angle <= self._gains.pose_tolerance_rad:
                self._pose = None
                self._mode = ControlMode.HOLD
                return safety.Request(safety.Twist(zero, zero), grip, now), ()
            lin, ang = modes.pose_twist(state.tcp_position_m, state.tcp_orientation_xyzw, target_p, target_q,
                                        gain_per_s=self._gains.pose_gain_per_s, max_linear_mps=max_lin,
                                        max_angular_radps=max_ang)  # fmt: skip
            return safety.Request(safety.Twist(lin, ang), grip, now), ()
        if self._mode is ControlMode.JOINT and self._joint is not None:
            target, max_speed = self._joint
            if float(np.max(np.abs(target - state.joint_positions_rad))) <= self._gains.joint_tolerance_rad:
                self._joint = None
                self._mode = ControlMode.HOLD
                return safety.Request(safety.Twist(zero, zero), grip, now), ()
            lin, ang = modes.joint_twist(state.jacobian, state.joint_positions_rad, target,
                                         gain_per_s=self._gains.joint_gain_per_s,
                                         max_joint_speed_radps=max_speed)  # fmt: skip
            return safety.Request(safety.Twist(lin, ang), grip, now), ()
        if self._mode is ControlMode.CHUNK:
            step = self.executor.due(now)
            self.chunk_ticks += 1
            if step is None:
                self.starved_ticks += 1
                return None, ()  # queue ran dry: the watchdog ramps the arm down until the next chunk
            self._step = step
            mapped = map_action(step.action, self._action_names, self.mapping)
            self._gripper_target = mapped.gripper_position_m
            return safety.Request(safety.Twist(mapped.linear_mps, mapped.angular_radps), mapped.gripper_position_m,
                                  step.stamp_ns), mapped.reasons  # fmt: skip
        return safety.Request(safety.Twist(zero, zero), grip, now), ()
