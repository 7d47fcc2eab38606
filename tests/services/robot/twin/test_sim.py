"""The twin's simulation: resets without warnings, twist tracking, a scripted pick-and-place, camera frames,
injected grasp slips, visual randomisation, a turned box and distractor objects, and the policy state's
quaternion continuity through a grasp."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is first imported (it picks its GL platform then)

import math
from collections.abc import Callable, Iterator

import mujoco
import numpy as np
import pytest
from numpy.typing import NDArray
from pydantic import ValidationError

from vlacell.contracts.scenario import Appearance, BoxSpec, CubeSpec, DistractorSpec, Scenario
from vlacell.contracts.state import StateConvention, orientation
from vlacell.robot.backends.base import BackendState
from vlacell.robot.kinematics import canonical_quat
from vlacell.robot.twin.model import CameraName, TwinModelConfig
from vlacell.robot.twin.sim import TwinConfig, TwinError, TwinSim

ZERO = np.zeros(3)


@pytest.fixture(scope="module")
def shared_sim() -> Iterator[TwinSim]:
    """One twin for the tests that reset it first (building one costs ~50 ms, its renderers more)."""
    sim = TwinSim(TwinConfig(stamp_epoch_ns=1_000_000_000))
    yield sim
    sim.close()


@pytest.fixture
def sim(shared_sim: TwinSim) -> TwinSim:
    shared_sim.reset(Scenario.default())
    return shared_sim


def rotation(state: BackendState) -> NDArray[np.float64]:
    x, y, z, w = state.tcp_orientation_xyzw
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.array([w, x, y, z]))
    return mat.reshape(3, 3)


def run(
    sim: TwinSim, seconds: float, linear: NDArray[np.float64] = ZERO, gripper: float | None = None
) -> None:
    for _ in range(round(seconds / sim.config.control_period_s)):
        sim.step(linear, ZERO, gripper)


class Scripted:
    """Twist toward a target pose: P gains 2 /s on position and orientation, clamped to 0.1 m/s and 0.5 rad/s."""

    def __init__(self, sim: TwinSim) -> None:
        self.sim = sim
        self.down = rotation(sim.state())

    def go(
        self,
        position: tuple[float, float, float],
        yaw_rad: float,
        gripper: float,
        on_step: Callable[[BackendState], None] | None = None,
        max_s: float = 6.0,
    ) -> None:
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        target = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ self.down
        start = self.sim.time_s
        while self.sim.time_s - start < max_s:
            state = self.sim.state()
            error = np.asarray(position) - state.tcp_position_m
            quat, rotvec = np.zeros(4), np.zeros(3)
            mujoco.mju_mat2Quat(quat, (target @ rotation(state).T).ravel())
            mujoco.mju_quat2Vel(rotvec, quat, 1.0)
            if np.linalg.norm(error) < 0.002 and np.linalg.norm(rotvec) < 0.01:
                return
            linear, angular = 2.0 * error, 2.0 * rotvec
            linear *= min(1.0, 0.1 / max(float(np.linalg.norm(linear)), 1e-9))
            angular *= min(1.0, 0.5 / max(float(np.linalg.norm(angular)), 1e-9))
            self.sim.step(linear, angular, gripper)
            if on_step is not None:
                on_step(state)
        pytest.fail(f"did not reach {position} within {max_s} s (at {self.sim.state().tcp_position_m})")


@pytest.mark.parametrize(
    "scenario",
    [
        Scenario.default(),
        Scenario.random(0, n_cubes=5),
        Scenario.random(1, n_cubes=3, box_shape="round"),
        Scenario.random(2, n_cubes=2, box_shape="cardboard"),
        Scenario.random(3, n_cubes=2, box_shape="cardboard", box_yaw_rad=1.2, n_distractors=3),
    ],
    ids=["default", "random-5", "random-round", "random-cardboard", "turned-box-distractors"],
)
def test_scenarios_run_one_second_without_mujoco_warnings(shared_sim: TwinSim, scenario: Scenario) -> None:
    shared_sim.reset(scenario)
    run(shared_sim, 1.0)
    assert shared_sim.warnings() == {}
    assert shared_sim.time_s == pytest.approx(1.0)
    poses = shared_sim.object_poses()
    distractors = {f"distractor_{i}" for i in range(len(scenario.distractors))}
    assert set(poses) == {f"cube_{c.color}" for c in scenario.cubes} | {"box"} | distractors
    for cube in scenario.cubes:  # the cubes lie still where the scenario put them
        position, _ = poses[f"cube_{cube.color}"]
        np.testing.assert_allclose(position, (*cube.position_m, 0.02), atol=5e-4)
    for i, d in enumerate(scenario.distractors):  # ... and so do the distractors, upright
        position, quat = poses[f"distractor_{i}"]
        np.testing.assert_allclose(position, (*d.position_m, d.geometry.height_m / 2), atol=1e-3)
        assert abs(quat[2]) == pytest.approx(abs(math.sin(d.yaw_rad / 2)), abs=1e-3)
    np.testing.assert_allclose(poses["box"][0], (*scenario.box.position_m, 0.0))
    assert poses["box"][1][2] == pytest.approx(math.sin(scenario.box.yaw_rad / 2), abs=1e-9)


def test_reset_state(sim: TwinSim) -> None:
    state = sim.state()
    np.testing.assert_allclose(state.joint_positions_rad, Scenario.default().start_joints_rad, atol=1e-3)
    np.testing.assert_allclose(state.tcp_position_m, (0.55, 0.0, 0.35), atol=1e-3)
    np.testing.assert_allclose(rotation(state)[:, 2], (0.0, 0.0, -1.0), atol=1e-3)  # pointing down
    assert np.linalg.norm(state.tcp_orientation_xyzw) == pytest.approx(1.0)
    assert state.tcp_orientation_xyzw[3] >= 0.0
    assert state.jacobian.shape == (6, 6)
    assert state.gripper_position_m == pytest.approx(0.025, abs=1e-4)
    assert state.stamp_ns == 1_000_000_000
    assert not state.protective_stop
    run(sim, 0.08)
    assert sim.state().stamp_ns == 1_000_000_000 + 80_000_000


@pytest.mark.parametrize("axis", [0, 1, 2], ids=["x", "y", "z"])
def test_a_twist_moves_the_tcp_at_the_commanded_velocity(sim: TwinSim, axis: int) -> None:
    linear = np.zeros(3)
    linear[axis] = 0.05
    run(sim, 0.3, linear)  # ramp: the servos settle in ~0.1 s
    p0, t0, r0 = sim.state().tcp_position_m, sim.time_s, rotation(sim.state())
    run(sim, 0.5, linear)
    velocity = (sim.state().tcp_position_m - p0) / (sim.time_s - t0)
    assert velocity[axis] == pytest.approx(0.05, rel=0.05)
    assert np.linalg.norm(np.delete(velocity, axis)) < 0.0025
    np.testing.assert_allclose(rotation(sim.state()), r0, atol=0.01)  # the orientation holds
    np.testing.assert_allclose(sim.state().tcp_linear_mps, linear, atol=0.0025)  # measured site velocity


def test_an_angular_twist_turns_the_tcp_at_the_commanded_rate(sim: TwinSim) -> None:
    for _ in range(round(0.3 / 0.008)):
        sim.step(ZERO, (0.0, 0.0, 0.2), None)
    r0, t0 = rotation(sim.state()), sim.time_s
    for _ in range(round(0.5 / 0.008)):
        sim.step(ZERO, (0.0, 0.0, 0.2), None)
    turn = rotation(sim.state()) @ r0.T
    assert math.atan2(turn[1, 0], turn[0, 0]) / (sim.time_s - t0) == pytest.approx(0.2, rel=0.05)


def test_hold_stops_the_arm(sim: TwinSim) -> None:
    run(sim, 0.3, np.array([0.1, 0.0, 0.0]))
    sim.hold()
    run(sim, 0.2)
    before = sim.state().tcp_position_m
    run(sim, 0.2)
    assert np.linalg.norm(sim.state().tcp_position_m - before) < 1e-4
    assert np.linalg.norm(sim.state().tcp_linear_mps) < 1e-3


def test_the_gripper_moves_at_the_configured_speed(sim: TwinSim) -> None:
    run(sim, 0.1, gripper=0.0)  # 0.1 m/s for 0.1 s: 10 mm of the 25
    assert sim.state().gripper_position_m == pytest.approx(0.015, abs=0.0025)  # fingers lag ~2 mm
    run(sim, 0.3, gripper=0.0)
    assert sim.state().gripper_position_m < 0.0005
    run(sim, 0.4, gripper=0.5)  # clipped to fully open
    assert sim.state().gripper_position_m == pytest.approx(0.025, abs=0.0005)


def test_a_scripted_pick_and_place(sim: TwinSim) -> None:
    ctl = Scripted(sim)
    cube = sim.scenario.cube("green")
    (cx, cy), (bx, by) = cube.position_m, sim.scenario.box.position_m
    ctl.go((cx, cy, 0.15), 0.0, 0.025)
    ctl.go((cx, cy, 0.02), 0.0, 0.025)  # TCP at the cube's centre, fingertips 5 mm above the table
    assert sim.task_status("green") == (False, False)
    run(sim, 0.5, gripper=0.0)
    assert 0.018 < sim.state().gripper_position_m < 0.021  # stopped by the 4 cm cube
    ctl.go((cx, cy, 0.05), 0.0, 0.0)
    assert sim.task_status("green") == (True, False)

    path = [0.0]
    last = [sim.state().tcp_position_m]

    def still_gripped(state: BackendState) -> None:
        path[0] += float(np.linalg.norm(state.tcp_position_m - last[0]))
        last[0] = state.tcp_position_m
        grasped, _ = sim.task_status("green")
        height = sim.object_poses()["cube_green"][0][2]
        assert grasped and height > 0.025, f"dropped the cube after {path[0]:.3f} m"

    ctl.go((cx, cy, 0.20), 0.0, 0.0, still_gripped)
    ctl.go((bx, by, 0.20), 0.0, 0.0, still_gripped)
    ctl.go((bx, by, 0.12), 0.0, 0.0, still_gripped)
    assert path[0] >= 0.5
    run(sim, 1.0, gripper=0.025)
    assert sim.task_status("green") == (False, True)
    ctl.go((bx, by, 0.25), 0.0, 0.025)
    assert sim.task_status("green") == (False, True)
    assert sim.warnings() == {}


@pytest.mark.parametrize(
    ("yaw_rad", "in_box"), [(math.pi / 2, True), (0.0, False)], ids=["turned", "positive-control"]
)
def test_a_cube_let_go_inside_a_turned_box_counts_in_the_box_s_own_frame(
    shared_sim: TwinSim, yaw_rad: float, in_box: bool
) -> None:
    """Dropped 8 cm from the cardboard box's centre along y: inside it turned a quarter (its long side along y,
    0.104 m inside), on or beyond the wall axis-aligned (0.074 m inside along y)."""
    box = BoxSpec(color="blue", shape="cardboard", position_m=(0.62, 0.30), yaw_rad=yaw_rad)
    shared_sim.reset(Scenario(cubes=(CubeSpec(color="green", position_m=(0.60, 0.0)),), box=box))
    ctl = Scripted(shared_sim)
    _grasp_and_lift(shared_sim, ctl, 0.20)
    bx, by = box.position_m
    ctl.go((bx, by + 0.08, 0.20), 0.0, 0.0)
    ctl.go((bx, by + 0.08, 0.12), 0.0, 0.0)
    run(shared_sim, 1.5, gripper=0.025)
    ctl.go((bx, by + 0.08, 0.25), 0.0, 0.025)
    run(shared_sim, 0.5)
    assert shared_sim.task_status("green") == (False, in_box)


def _red_pixels(frame: NDArray[np.uint8]) -> int:
    r, g, b = (frame[..., k].astype(np.int16) for k in range(3))
    return int(np.count_nonzero((r > 150) & (g < 60) & (b < 60)))


def test_distractors_show_in_the_cameras_and_are_parked_when_the_next_scene_has_none(
    shared_sim: TwinSim,
) -> None:
    can = DistractorSpec(kind="can", color="red", position_m=(0.45, -0.25))
    plain = Scenario.default()
    shared_sim.reset(plain.model_copy(update={"distractors": (can,)}))
    assert _red_pixels(shared_sim.render("top")) > 50, "the red can is in view"
    shared_sim.reset(plain)
    assert _red_pixels(shared_sim.render("top")) == 0, "parked out of view (nothing else in the cell is red)"
    assert set(shared_sim.object_poses()) == {"cube_green", "box"}
    run(shared_sim, 0.5)
    assert shared_sim.warnings() == {}


def test_cameras_give_frames_of_the_configured_size_that_change_when_the_arm_moves() -> None:
    sizes = {"top": (160, 120), "side": (128, 96), "wrist": (96, 96)}
    sim = TwinSim(TwinConfig(model=TwinModelConfig(camera_sizes=sizes)))
    try:
        sim.reset(Scenario.default())
        before = {name: sim.render(name) for name in sizes}  # type: ignore[arg-type]
        run(sim, 0.5, np.array([0.0, 0.1, -0.1]))
        for name, (width, height) in sizes.items():
            frame = sim.render(name)  # type: ignore[arg-type]
            assert frame.shape == (height, width, 3) and frame.dtype == np.uint8
            assert frame.reshape(-1, 3).std(axis=0).max() > 10.0  # not a constant colour
            diff = np.abs(frame.astype(np.int16) - before[name].astype(np.int16))
            assert diff.mean() > 0.5, f"{name} did not change"
        assert len(sim._renderers) == 3  # one renderer per frame size, reused
        sim.render("top")
        assert len(sim._renderers) == 3
    finally:
        sim.close()


def test_misuse_is_refused_clearly(shared_sim: TwinSim) -> None:
    with pytest.raises(TwinError, match="reset"):
        TwinSim().step(ZERO, ZERO)
    shared_sim.reset(Scenario.default())
    with pytest.raises(ValueError, match="finite"):
        shared_sim.step((math.nan, 0.0, 0.0), ZERO)
    with pytest.raises(ValueError, match="unknown camera"):
        shared_sim.render("front")  # type: ignore[arg-type]
    with pytest.raises(KeyError, match="no blue cube"):
        shared_sim.task_status("blue")
    with pytest.raises(ValidationError, match="whole multiple"):
        TwinConfig(control_period_s=0.005)


def test_resets_are_deterministic(shared_sim: TwinSim) -> None:
    scenario = Scenario.random(11, n_cubes=3)
    runs = []
    for _ in range(2):
        shared_sim.reset(scenario)
        run(shared_sim, 0.4, np.array([0.05, -0.05, -0.05]), gripper=0.01)
        runs.append(shared_sim.state())
    np.testing.assert_array_equal(runs[0].joint_positions_rad, runs[1].joint_positions_rad)
    assert runs[0].stamp_ns == runs[1].stamp_ns


@pytest.mark.parametrize(
    ("name", "profile"),
    [
        ("x", [((0.15, 0.0, 0.0), 1.0), ((0.0, 0.0, 0.0), 0.5)]),
        ("y", [((0.0, 0.15, 0.0), 1.0), ((0.0, 0.0, 0.0), 0.5)]),
        ("down", [((0.0, 0.0, -0.1), 1.0), ((0.0, 0.0, 0.0), 0.5)]),
        ("up", [((0.0, 0.0, 0.1), 1.0), ((0.0, 0.0, 0.0), 0.5)]),
        ("reversal", [((0.1, -0.1, 0.05), 1.5), ((-0.1, 0.1, -0.05), 1.5), ((0.0, 0.0, 0.0), 0.5)]),
        ("fast-down", [((0.0, 0.0, -0.25), 0.6), ((0.0, 0.0, 0.0), 0.5)]),
        ("fast-xy", [((0.2, 0.15, 0.0), 0.8), ((0.0, 0.0, 0.0), 0.5)]),
    ],
)
def test_the_tcp_speed_stays_within_ten_percent_of_the_command(
    sim: TwinSim, name: str, profile: list[tuple[tuple[float, float, float], float]]
) -> None:
    """Commands ramp like the safety layer's (2 m/s^2); the measured TCP speed never exceeds the largest command
    of the last 100 ms by more than 10 % (a servo that lags a stop coasts below that, it does not overshoot)."""
    sim.reset(Scenario.default())
    dt = sim.config.control_period_s
    cmd: NDArray[np.float64] = np.zeros(3)
    recent: list[float] = []
    worst = 0.0
    for target, seconds in profile:
        for _ in range(round(seconds / dt)):
            cmd = np.asarray(cmd + np.clip(np.array(target) - cmd, -2.0 * dt, 2.0 * dt), dtype=np.float64)
            sim.step(cmd, np.zeros(3))
            measured = float(np.linalg.norm(sim.state().tcp_linear_mps))
            recent = [*recent[-12:], float(np.linalg.norm(cmd))]
            if max(recent) > 0.02:
                worst = max(worst, measured / max(recent) - 1.0)
    assert worst <= 0.10, f"{name}: the TCP ran {100 * worst:.0f} % faster than commanded"


def _grasp_and_lift(
    sim: TwinSim, ctl: Scripted, height_m: float, on_step: Callable[[BackendState], None] | None = None
) -> None:
    cube = sim.scenario.cube("green")
    cx, cy = cube.position_m
    ctl.go((cx, cy, 0.15), 0.0, 0.025, on_step)
    ctl.go((cx, cy, 0.02), 0.0, 0.025, on_step)
    run(sim, 0.5, gripper=0.0)
    ctl.go((cx, cy, height_m), 0.0, 0.0, on_step)


@pytest.mark.parametrize(("slips", "dropped"), [(0, False), (1, True)], ids=["no-slip", "one-slip"])
def test_an_injected_grasp_slip_drops_a_lifted_cube_once(
    shared_sim: TwinSim, slips: int, dropped: bool
) -> None:
    shared_sim.reset(Scenario.default().model_copy(update={"grasp_slips": slips}))
    ctl = Scripted(shared_sim)
    _grasp_and_lift(shared_sim, ctl, 0.15)
    run(shared_sim, 0.8, gripper=0.0)  # the slip lasts 0.4 s; the cube falls 10 cm in ~0.15 s
    height = shared_sim.object_poses()["cube_green"][0][2]
    grasped, _ = shared_sim.task_status("green")
    if dropped:
        assert not grasped and height < 0.05, f"the cube is still held at {height:.3f} m"
        # the slip is spent: picked again, the cube stays in the fingers (the grip is as strong as before)
        shared_sim.hold()
        _grasp_and_lift(shared_sim, ctl, 0.15)
        run(shared_sim, 0.8, gripper=0.0)
    assert shared_sim.task_status("green")[0], "held (positive control: the grip holds without a slip due)"
    assert shared_sim.object_poses()["cube_green"][0][2] > 0.1


def test_appearance_changes_the_render_and_a_plain_reset_restores_it(shared_sim: TwinSim) -> None:
    plain = Scenario.default()
    shared_sim.reset(plain)
    static: tuple[CameraName, ...] = ("top", "side")
    before = {name: shared_sim.render(name) for name in static}
    look = Appearance(light_scale=1.6, table_rgb=(0.3, 0.5, 0.3), camera_shift_m=(0.03, 0.0, 0.02))
    shared_sim.reset(plain.model_copy(update={"appearance": look}))
    for name, frame in before.items():
        changed = np.abs(shared_sim.render(name).astype(np.int16) - frame.astype(np.int16)).mean()
        assert changed > 5.0, f"{name} looks the same"
    shared_sim.reset(plain)
    for name, frame in before.items():
        assert np.array_equal(shared_sim.render(name), frame), f"{name} kept the randomised look"


def test_the_policy_state_keeps_its_quaternion_sign_through_a_grasp_where_the_wire_flips(
    shared_sim: TwinSim,
) -> None:
    """The wire's canonical quaternion (w >= 0) flips sign while the gripper points down; the composed state
    (hemisphere of the tool-down pose) must not jump between ticks."""
    shared_sim.reset(Scenario.default())
    ctl = Scripted(shared_sim)
    quats: list[NDArray[np.float64]] = []
    wire: list[NDArray[np.float64]] = []

    def record(state: BackendState) -> None:
        q = np.asarray(state.tcp_orientation_xyzw, dtype=np.float64)
        wire.append(canonical_quat(q))
        quats.append(orientation(q, StateConvention()))

    _grasp_and_lift(shared_sim, ctl, 0.15, record)
    cube = shared_sim.scenario.cube("green")
    ctl.go((cube.position_m[0], cube.position_m[1] + 0.1, 0.15), 0.5, 0.0, record)  # a yaw of 0.5 rad too
    steps = np.linalg.norm(np.diff(np.array(quats), axis=0), axis=1)
    wire_steps = np.linalg.norm(np.diff(np.array(wire), axis=0), axis=1)
    assert len(quats) > 200
    assert wire_steps.max() > 1.0, "positive control: the canonical sign flips during the grasp"
    assert steps.max() < 0.05, f"the state's quaternion jumped by {steps.max():.3f}"
