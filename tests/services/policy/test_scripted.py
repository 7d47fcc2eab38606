"""The scripted expert: prompt parsing, errors, chunks, phases, and solving the twin's pick-and-place."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is first imported (it picks its GL platform then)

import numpy as np
import pytest

from vlacell.contracts.messages import Header, ObjectPose, SceneState
from vlacell.contracts.reference import REFERENCE_ACTION_NAMES, ActionMapping
from vlacell.contracts.scenario import Scenario
from vlacell.policy.runners.base import RUNNERS, PolicyInput, RunnerError, make_runner
from vlacell.policy.runners.scripted import Phase, ScriptedConfig, ScriptedRunner, parse_task
from vlacell.robot.backends.mujoco import MujocoBackend, MujocoConfig
from vlacell.robot.control import ControlLoop, Tick
from vlacell.robot.executor import ActionExecutor
from vlacell.robot.safety import SafetyLimits

TASK = "Pick up the green cube and put it in the blue box."
DOWN = (0.0, 1.0, 0.0, 0.0)  # TCP pointing down, xyzw
IDENTITY = (0.0, 0.0, 0.0, 1.0)
S = 1_000_000_000


def scene(*cubes: tuple[str, tuple[float, float, float]], box: str = "blue") -> SceneState:
    objects = [ObjectPose(name=f"cube_{c}", kind="cube", color=c, position_m=p, orientation_xyzw=IDENTITY)
               for c, p in cubes]  # fmt: skip
    objects.append(ObjectPose(name="box", kind="box", color=box, shape="square", position_m=(0.62, 0.38, 0.0),
                              orientation_xyzw=IDENTITY))  # fmt: skip
    return SceneState(header=Header(stamp_ns=0, seq=0, source="test"), objects=tuple(objects))


GREEN = ("green", (0.6, 0.0, 0.02))


def obs(tcp: tuple[float, float, float], *, t_s: float = 0.0, grip: float | None = 0.025, task: str = TASK,
        state: SceneState | None = None, with_scene: bool = True) -> PolicyInput:  # fmt: skip
    return PolicyInput(images={}, state=np.array([*tcp, *DOWN], dtype=np.float32), task=task,
                       stamp_ns=round(t_s * S), scene=(state or scene(GREEN)) if with_scene else None,
                       gripper_position_m=grip)  # fmt: skip


def phase(runner: ScriptedRunner) -> Phase:
    return runner.phase  # (a call, so mypy does not narrow the attribute across infer calls)


def test_the_prompt_names_the_cube_and_the_box() -> None:
    assert parse_task(TASK) == ("green", "blue")
    assert parse_task("Put the Grey cube into the black round box") == ("gray", "black")
    assert parse_task("Pick up the cube and put it in the box.") == (None, None)
    with pytest.raises(RunnerError, match="several cube colours"):
        parse_task("Pick up the green cube or the yellow cube and put it in the blue box.")


def test_the_target_must_be_in_the_scene_and_no_colour_takes_the_nearest_cube() -> None:
    runner = ScriptedRunner(ScriptedConfig())
    out = runner.infer(obs((0.55, 0.0, 0.35), task="Put the cube in the box."))  # one cube: take it
    assert out.actions.shape == (15, 7)
    two = scene(GREEN, ("yellow", (0.5, -0.2, 0.02)))
    # no colour named among several cubes (the reference's T6): the one nearest the TCP, kept for the task
    near_yellow = runner.infer(obs((0.5, -0.15, 0.35), task="Put the cube in the box.", state=two))
    assert near_yellow.actions[0, 1] < 0, "heads for the yellow cube at y = -0.2"
    assert runner._chosen == "cube_yellow"
    runner.infer(obs((0.6, 0.0, 0.35), task="Put the cube in the box.", state=two))  # now nearer green
    assert runner._chosen == "cube_yellow", "the choice holds for the whole task"
    runner.reset()
    runner.infer(obs((0.6, 0.0, 0.35), task="Put the cube in the box.", state=two))
    assert runner._chosen == "cube_green"
    with pytest.raises(RunnerError, match="the orange cube is not in the scene"):
        runner.infer(obs((0.55, 0.0, 0.35), task="Pick up the orange cube.", state=two))
    with pytest.raises(RunnerError, match="the black box is not in the scene"):
        runner.infer(obs((0.55, 0.0, 0.35), task="Put the green cube in the black box."))


def test_missing_inputs_are_refused() -> None:
    runner = ScriptedRunner(ScriptedConfig())
    with pytest.raises(RunnerError, match=r"sim\.scene"):
        runner.infer(obs((0.55, 0.0, 0.35), with_scene=False))
    with pytest.raises(RunnerError, match="gripper"):
        runner.infer(obs((0.55, 0.0, 0.35), grip=None))


def test_the_chunk_is_a_bounded_reference_action_that_decelerates_into_the_waypoint() -> None:
    config = ScriptedConfig()
    out = ScriptedRunner(config).infer(obs((0.55, 0.0, 0.35)))
    assert out.actions.shape == (15, 7) and out.actions.dtype == np.float32
    assert out.action_names == REFERENCE_ACTION_NAMES and out.step_period_s == pytest.approx(1 / 30)
    assert np.all(np.abs(out.actions) <= 1.0) and set(out.actions[:, 6].tolist()) == {0.0}
    assert out.actions[0, 0] > 0 and out.actions[0, 2] < 0  # towards (0.6, 0, 0.15)
    np.testing.assert_allclose(np.linalg.norm(out.actions[0, :3]), 1.0, rtol=1e-5)  # far: full speed
    near = ScriptedRunner(config).infer(obs((0.6, 0.0, 0.17)))  # 2 cm above the approach waypoint
    travel = near.actions[:, 2].sum() * config.linear_scale_mps * config.step_period_s
    assert -0.02 < travel < -0.015  # most of the way, never past it
    assert np.all(np.diff(np.abs(near.actions[:, 2])) <= 1e-6)  # slowing down


def test_a_late_call_continues_from_the_current_phase() -> None:
    runner = ScriptedRunner(ScriptedConfig())
    runner.infer(obs((0.55, 0.0, 0.35)))
    assert phase(runner) is Phase.APPROACH
    out = runner.infer(obs((0.6, 0.0, 0.15), t_s=2.0))  # above the cube: go down, fingers open
    assert phase(runner) is Phase.DESCEND and out.actions[0, 2] < 0 and out.actions[0, 6] == 0.0
    out = runner.infer(obs((0.6, 0.0, 0.02), t_s=4.0))
    assert phase(runner) is Phase.CLOSE and np.all(out.actions[:, :6] == 0) and np.all(out.actions[:, 6] == 1)
    runner.infer(obs((0.6, 0.0, 0.02), t_s=4.1, grip=0.02))
    assert phase(runner) is Phase.CLOSE  # squeezing: the dwell has not passed
    out = runner.infer(obs((0.6, 0.0, 0.02), t_s=4.5, grip=0.02))
    assert phase(runner) is Phase.LIFT and out.actions[0, 2] > 0 and np.all(out.actions[:, 6] == 1)
    held = scene(("green", (0.6, 0.0, 0.08)))
    out = runner.infer(obs((0.6, 0.0, 0.08), t_s=9.0, grip=0.02, state=held))  # late: half way up
    assert phase(runner) is Phase.LIFT and out.actions[0, 2] > 0 and out.actions[0, 6] == 1.0
    assert runner.info()["phase"] == "lift" and runner.info()["chunk_size"] == 15
    runner.infer(obs((0.6, 0.0, 0.1), t_s=9.5, grip=0.001, state=held))  # dropped it: start over
    assert phase(runner) is Phase.APPROACH
    runner.infer(obs((0.6, 0.0, 0.15), t_s=10.0))
    assert phase(runner) is Phase.DESCEND
    runner.reset()
    assert phase(runner) is Phase.APPROACH


def test_the_runner_is_registered() -> None:
    config = RUNNERS.parse({"type": "scripted", "chunk_size": 10})
    assert isinstance(config, ScriptedConfig) and isinstance(make_runner(config), ScriptedRunner)
    with pytest.raises(ValueError, match="overshoot"):
        ScriptedConfig(p_gain_per_s=40.0)


def run_episode(scenario: Scenario, limit_s: float = 40.0) -> tuple[bool, bool, float, float]:
    """The real twin, control loop and executor, with the runner asked for a chunk whenever the executor needs
    one: (grasped at some point, in the box at the end, simulated seconds, how far the distractors moved at most
    (m))."""
    config = ScriptedConfig()
    runner = make_runner(config)
    runner.load()
    backend = MujocoBackend(MujocoConfig(scenario=scenario, stamp_epoch_ns=S))
    backend.connect()
    executor = ActionExecutor()
    mapping = ActionMapping(linear_scale_mps=config.linear_scale_mps, angular_scale_radps=config.angular_scale_radps,
                            gripper_threshold=config.gripper_threshold)  # fmt: skip
    ticks: list[Tick] = []
    loop = ControlLoop(backend, SafetyLimits(), executor, mapping, ticks.append, action_names=REFERENCE_ACTION_NAMES,
                       realtime=False)  # fmt: skip
    loop.mailbox.chunk_mode = True
    color, period_ns = scenario.cubes[0].color, round(config.step_period_s * S)
    task = f"Pick up the {color} cube and put it in the {scenario.box.color} box."
    grasped, done_at, now = False, None, S
    try:
        while now - S < limit_s * S and (done_at is None or now < done_at + S // 2):
            state = backend.read_state()
            now = state.stamp_ns
            if executor.needs_chunk(now):
                objects = tuple(backend.scene_objects())
                observation = PolicyInput(
                    images={}, state=np.array([*state.tcp_position_m, *state.tcp_orientation_xyzw], np.float32),
                    task=task, stamp_ns=now, scene=SceneState(header=Header(stamp_ns=now, seq=0, source="test"),
                    objects=objects), gripper_position_m=state.gripper_position_m)  # fmt: skip
                out = runner.infer(observation)
                executor.add_chunk(
                    now + period_ns * np.arange(1, len(out.actions) + 1), out.actions, now, now
                )
            loop.tick()
            backend.wait_cycle()
            grasped |= backend.task_status(color)[0]
            if done_at is None and runner.info()["phase"] == "done":
                done_at = now
        assert all(t.mode.value != "estop" for t in ticks) and backend.sim.warnings() == {}
        poses = backend.object_poses()
        moved = [
            float(np.linalg.norm(poses[f"distractor_{i}"][0][:2] - np.array(d.position_m)))
            for i, d in enumerate(scenario.distractors)
        ]
        return grasped, backend.task_status(color)[1], (now - S) / S, max(moved, default=0.0)
    finally:
        backend.close()


@pytest.mark.parametrize(
    "scenario",
    [
        Scenario.default(),
        Scenario.random(1),  # cube near the base, turned by 43 deg
        Scenario.random(7, n_cubes=3),
        Scenario.random(11, n_cubes=5, box_shape="round"),
        # the box turned by -40 deg; a can, a puck and a bar, one of them under the path from the cube to the box
        Scenario.random(20, n_cubes=2, box_shape="cardboard", box_yaw_rad=0.8, n_distractors=3),
    ],
    ids=["default", "random-1", "random-3-cubes", "random-5-cubes-round", "turned-box-3-distractors"],
)
def test_the_scripted_expert_solves_the_twin_pick_and_place(scenario: Scenario) -> None:
    grasped, in_box, seconds, moved_m = run_episode(scenario)
    assert grasped, "the cube was never grasped"
    assert in_box, f"the cube is not in the box after {seconds:.1f} s"
    assert seconds < 25.0
    assert moved_m < 0.005, f"a distractor was pushed {moved_m * 100:.1f} cm"
