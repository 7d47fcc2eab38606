"""The control loop on the real-UR backend with the fake controller: every mode goes through the safety layer."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from tests.services.robot.fake_rtde import FakeControl, FakeController, FakeReceive
from vlacell.contracts.messages import ControlMode
from vlacell.contracts.reference import REFERENCE_ACTION_NAMES, ActionMapping
from vlacell.core.clock import ManualClock
from vlacell.robot.backends.ur_rtde import UrRtdeBackend, UrRtdeConfig
from vlacell.robot.control import ControlLoop, Tick
from vlacell.robot.executor import ActionExecutor
from vlacell.robot.safety import SafetyLimits


class Rig:
    def __init__(self) -> None:
        self.clock = ManualClock(start_ns=0, epoch_ns=0)
        self.controller = FakeController(self.clock)
        self.backend = UrRtdeBackend(
            UrRtdeConfig(host="fake", gripper_enabled=False),
            control_factory=lambda h, f: FakeControl(self.controller),
            receive_factory=lambda h, f: FakeReceive(self.controller),
            clock=self.clock,
        )
        self.backend.connect()
        self.ticks: list[Tick] = []
        self.loop = ControlLoop(self.backend, SafetyLimits(workspace_min_m=(-1.5, -1.5, -0.5)), ActionExecutor(),
                                ActionMapping(), self.ticks.append, action_names=REFERENCE_ACTION_NAMES,
                                realtime=False)  # fmt: skip

    def run(self, n: int) -> Tick:
        for _ in range(n):
            self.loop.tick()
            self.backend.wait_cycle()
        return self.ticks[-1]

    @property
    def now(self) -> int:
        return self.clock.now_ns()


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig()
    yield r
    r.backend.close()


def send_twist(rig: Rig, linear: tuple[float, float, float], timeout_ms: int = 100) -> None:
    box = rig.loop.mailbox
    with box.lock:
        box.twist = (np.array(linear), np.zeros(3), None, timeout_ms)


def hold_twist(rig: Rig, linear: tuple[float, float, float], ticks: int) -> Tick:
    """Teleop streams commands: re-send every 10 ticks (20 ms) for ``ticks`` ticks."""
    for _ in range(ticks // 10):
        send_twist(rig, linear)
        rig.run(10)
    return rig.ticks[-1]


def test_idle_loop_holds_still_without_reasons(rig: Rig) -> None:
    tick = rig.run(10)
    assert tick.mode is ControlMode.IDLE and tick.result.reasons == ()
    assert np.allclose(tick.result.twist.linear_mps, 0)


def test_teleop_twist_is_applied_and_published_as_applied(rig: Rig) -> None:
    send_twist(rig, (0.05, 0.0, 0.0))
    tick = rig.run(20)
    assert tick.mode is ControlMode.TWIST
    np.testing.assert_allclose(tick.result.twist.linear_mps, [0.05, 0, 0])
    assert rig.controller.speedl_args[-1][0][:3] == pytest.approx([0.05, 0, 0])


def test_over_speed_teleop_is_clamped_with_a_reason(rig: Rig) -> None:
    tick = hold_twist(rig, (2.0, 0.0, 0.0), 200)
    assert np.linalg.norm(tick.result.twist.linear_mps) == pytest.approx(0.25)
    assert any("linear speed clamped" in r for r in tick.result.reasons)


def test_watchdog_stops_the_arm_within_timeout_plus_one_period(rig: Rig) -> None:
    hold_twist(rig, (0.25, 0.0, 0.0), 200)  # streaming at full speed
    assert rig.ticks[-1].result.twist.linear_mps[0] == pytest.approx(0.25)
    last_command_ns = rig.ticks[-10].state.stamp_ns  # the tick that first applied the last command
    period_ns = int(rig.backend.control_period_s * 1e9)
    rig.run(200)  # commands cease
    after = list(rig.ticks[-200:])
    first_stop = next(t for t in after if any("watchdog" in r for r in t.result.reasons))
    assert first_stop.state.stamp_ns - last_command_ns <= 100_000_000 + period_ns
    ramp_ns = int(0.25 / SafetyLimits().stop_linear_decel_mps2 * 1e9) + period_ns
    at_rest = next(t for t in after if np.allclose(t.result.twist.linear_mps, 0))
    assert at_rest.state.stamp_ns - first_stop.state.stamp_ns <= ramp_ns
    assert np.allclose(after[-1].state.tcp_linear_mps, 0, atol=1e-9), "the arm itself is at rest"


def test_estop_latches_until_reset(rig: Rig) -> None:
    send_twist(rig, (0.05, 0.0, 0.0))
    rig.run(10)
    with rig.loop.mailbox.lock:
        rig.loop.mailbox.estop = "operator"
    rig.run(50)
    send_twist(rig, (0.05, 0.0, 0.0))  # a fresh command does not clear it
    tick = rig.run(20)
    assert tick.mode is ControlMode.ESTOP and np.allclose(tick.result.twist.linear_mps, 0)
    assert tick.result.state.estop_reason == "operator"
    with rig.loop.mailbox.lock:
        rig.loop.mailbox.estop_reset = True
    send_twist(rig, (0.05, 0.0, 0.0))
    tick = rig.run(20)
    assert tick.mode is ControlMode.TWIST and tick.result.twist.linear_mps[0] > 0


def test_protective_stop_stops_and_is_reported(rig: Rig) -> None:
    hold_twist(rig, (0.05, 0.0, 0.0), 20)
    rig.controller.protective = True
    tick = rig.run(5)
    assert tick.result.stopped and any("protective" in r for r in tick.result.reasons)


def test_pose_target_is_reached_then_held(rig: Rig) -> None:
    start = rig.run(1).state
    target = start.tcp_position_m + np.array([0.05, -0.03, 0.02])
    with rig.loop.mailbox.lock:
        rig.loop.mailbox.pose = (target, start.tcp_orientation_xyzw.copy(), 0.1, 0.5)
    for _ in range(3000):
        tick = rig.run(1)
        if tick.mode is ControlMode.HOLD:
            break
    assert tick.mode is ControlMode.HOLD
    np.testing.assert_allclose(tick.state.tcp_position_m, target, atol=2e-3)


def test_joint_target_is_reached(rig: Rig) -> None:
    start = rig.run(1).state
    target = start.joint_positions_rad + np.array([0.1, -0.05, 0.05, 0.0, 0.1, -0.1])
    with rig.loop.mailbox.lock:
        rig.loop.mailbox.joint = (target, 0.5)
    for _ in range(3000):
        tick = rig.run(1)
        if tick.mode is ControlMode.HOLD:
            break
    np.testing.assert_allclose(tick.state.joint_positions_rad, target, atol=0.01)


def test_policy_chunk_runs_scaled_and_a_teleop_command_preempts_it(rig: Rig) -> None:
    rig.run(1)
    now = rig.ticks[-1].state.stamp_ns
    stamps = now + np.arange(1, 31, dtype=np.int64) * 33_333_333
    actions = np.tile(np.array([1.0, 0, 0, 0, 0, 0, 1.0]), (30, 1))
    rig.loop.executor.add_chunk(stamps, actions, chunk_stamp_ns=now, now_ns=now)
    with rig.loop.mailbox.lock:
        rig.loop.mailbox.chunk_mode = True
    tick = rig.run(100)
    assert tick.mode is ControlMode.CHUNK
    np.testing.assert_allclose(tick.result.twist.linear_mps, [0.05, 0, 0], atol=1e-9)
    assert tick.result.gripper_position_m == 0.0  # gripper.pos 1.0 > 0.5: close
    send_twist(rig, (0.0, 0.02, 0.0))
    tick = rig.run(5)
    assert tick.mode is ControlMode.TWIST and rig.loop.executor.remaining_steps(tick.state.stamp_ns) == 0


def test_nan_in_a_policy_action_never_reaches_the_motor(rig: Rig) -> None:
    rig.run(1)
    now = rig.ticks[-1].state.stamp_ns
    stamps = now + np.arange(1, 4, dtype=np.int64) * 33_333_333
    good = np.tile(np.array([0.5, 0, 0, 0, 0, 0, 0.0]), (3, 1))
    rig.loop.executor.add_chunk(stamps, good, chunk_stamp_ns=now, now_ns=now)
    with rig.loop.mailbox.lock:
        rig.loop.mailbox.chunk_mode = True
    rig.run(20)
    # the executor refuses non-finite chunks outright; a NaN that slips through mapping is stopped by safety
    with pytest.raises(ValueError, match="finite"):
        rig.loop.executor.add_chunk(stamps + 10**9, good * np.nan, chunk_stamp_ns=now, now_ns=now)
    for args in rig.controller.speedl_args:
        assert all(np.isfinite(args[0]))
