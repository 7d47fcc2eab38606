"""The robot service as a process: the twin behind Zenoh and HTTP, driven from this test process."""

from __future__ import annotations

import asyncio
import re
import time
from typing import Any

import numpy as np
import pytest

from tests.services.robot.conftest import Cell, chunk_now
from vlacell.contracts.messages import (
    ControlMode,
    EpisodeEvent,
    EpisodeEventKind,
    PoseCommand,
    encode,
    encoding_of,
)
from vlacell.contracts.scenario import RandomScenario, ScenarioRequest
from vlacell.contracts.topics import topic

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]


async def test_state_health_and_scenario(cell: Cell) -> None:
    state = await cell.latest()
    assert state.header.source == "robot" and state.mode in (ControlMode.IDLE, ControlMode.HOLD)
    assert state.tcp_orientation_xyzw[3] >= 0
    body = (await cell.http("GET", "/state")).json()
    assert body["mode"] in ("idle", "hold") and len(body["joint_positions_rad"]) == 6
    assert (await cell.http("GET", "/scenario")).json()["cubes"][0]["color"] == "green"
    metrics = (await cell.http("GET", "/metrics")).text
    assert "vlacell_robot_ticks_total" in metrics


async def test_teleop_twist_moves_the_twin_and_the_watchdog_stops_it(cell: Cell) -> None:
    await cell.authority("teleop")
    start = await cell.latest()
    assert start.authority == "teleop"
    await cell.stream_twist((0.05, 0.0, 0.0), 1.0)
    moving = await cell.latest()
    assert moving.mode is ControlMode.TWIST
    assert moving.applied_linear_mps == pytest.approx((0.05, 0.0, 0.0), abs=1e-6)
    moved = np.subtract(moving.tcp_position_m, start.tcp_position_m)
    # on the twin's clock (a loaded machine can run the simulation slower than wall time)
    expected = 0.05 * (moving.header.stamp_ns - start.header.stamp_ns) / 1e9
    assert 0.6 * expected < moved[0] < 1.1 * expected, (moved, expected)
    await asyncio.sleep(0.3)  # commands ceased: the deadman ramps to zero
    stopped = await cell.latest()
    assert stopped.applied_linear_mps == (0.0, 0.0, 0.0)
    assert np.linalg.norm(stopped.tcp_linear_mps) < 0.005


async def test_estop_latches_until_reset_over_http(cell: Cell) -> None:
    await cell.authority("teleop")
    assert (await cell.http("POST", "/estop", json={"reason": "test"})).status_code == 200
    await cell.stream_twist((0.05, 0.0, 0.0), 0.4)
    state = await cell.latest()
    assert state.estop_latched and state.mode is ControlMode.ESTOP
    assert state.applied_linear_mps == (0.0, 0.0, 0.0)
    assert any("e-stop" in r for r in state.safety_reasons)
    assert (await cell.http("GET", "/readyz")).status_code == 503
    assert (await cell.http("POST", "/estop/reset")).status_code == 200
    await cell.stream_twist((0.05, 0.0, 0.0), 0.4)
    state = await cell.latest()
    assert not state.estop_latched and state.applied_linear_mps[0] > 0


async def test_a_chunk_outside_an_episode_never_moves_the_arm(cell: Cell) -> None:
    pub = cell.bus.publisher(topic("policy.actions"))
    await pub.wait_matched(timeout_s=10)
    for _ in range(3):
        pub.put(chunk_now(pub, (await cell.latest()).header.stamp_ns, n=150))
        await asyncio.sleep(0.2)
    await asyncio.sleep(0.3)
    state = await cell.latest()
    assert state.mode is not ControlMode.CHUNK and max(abs(v) for v in state.applied_linear_mps) < 1e-6
    metrics = (await cell.http("GET", "/metrics")).text
    assert (
        'vlacell_robot_chunks_refused_total{service="robot"' in metrics
        and 'reason="no_episode"} 3' in metrics
    )
    # positive control: the same chunk inside an episode moves the arm
    events = cell.bus.publisher(topic("episode.events"))
    events.put(
        EpisodeEvent(header=events.header(), episode_id="ep-c", kind=EpisodeEventKind.STARTED, task="t")
    )
    await asyncio.sleep(0.3)
    pub.put(chunk_now(pub, (await cell.latest()).header.stamp_ns))
    await asyncio.sleep(0.4)
    assert (await cell.latest()).mode is ControlMode.CHUNK
    events.put(EpisodeEvent(header=events.header(), episode_id="ep-c", kind=EpisodeEventKind.STOPPED))


async def test_policy_chunk_runs_and_the_executor_asks_for_more(cell: Cell) -> None:
    requests = cell.bus.subscribe(topic("robot.chunk_request"))
    pub = cell.bus.publisher(topic("policy.actions"))
    events = cell.bus.publisher(topic("episode.events"))
    await pub.wait_matched(timeout_s=10)
    events.put(
        EpisodeEvent(header=events.header(), episode_id="ep-r", kind=EpisodeEventKind.STARTED, task="t")
    )
    await asyncio.sleep(0.3)
    now = (await cell.latest()).header.stamp_ns
    n = 30
    pub.put(chunk_now(pub, now, n))
    await asyncio.sleep(0.4)
    state = await cell.latest()
    assert state.mode is ControlMode.CHUNK
    assert state.applied_linear_mps[1] == pytest.approx(0.05, abs=1e-6)
    # the chain's robot end: the step's chunk, and when it arrived (after it was sent, before this tick)
    assert state.applied_observation_stamp_ns == now
    received = state.applied_chunk_received_ns
    assert received is not None and now <= received <= state.header.stamp_ns
    first = (await asyncio.wait_for(requests.get(), 3)).message  # the episode start asks at once
    assert first.remaining_steps == 0 and first.last_chunk_stamp_ns == 0
    request = first
    while request.last_chunk_stamp_ns == 0:  # then, running the chunk, it asks for the next one at half
        request = (await asyncio.wait_for(requests.get(), 3)).message
    assert request.remaining_steps <= n // 2 and request.last_chunk_stamp_ns == now
    metrics = (await cell.http("GET", "/metrics")).text
    for stage in (
        "chunk_to_received",
        "received_to_applied",
        "capture_to_applied",
    ):  # one chunk, counted once
        assert re.search(rf'vlacell_robot_stage_ms_count\{{[^}}]*stage="{stage}"\}} 1\n', metrics), stage


async def test_one_authority_at_a_time_and_the_arm_holds_when_it_changes(cell: Cell) -> None:
    """The policy has the arm at start: twists are refused (counted), chunks run. Handed to teleop, the running
    chunk stops at once, chunks are refused and twists move the arm; handed back, the twist is dropped."""
    state = await cell.latest()
    assert state.authority == "policy"
    await cell.stream_twist((0.0, 0.05, 0.0), 0.4)
    state = await cell.latest()
    assert state.mode is not ControlMode.TWIST and max(abs(v) for v in state.applied_linear_mps) < 1e-6
    assert (await cell.http("GET", "/authority")).json()["commands_refused"]["twist"] > 5
    pub = cell.bus.publisher(topic("policy.actions"))
    events = cell.bus.publisher(topic("episode.events"))
    await pub.wait_matched(timeout_s=10)
    events.put(
        EpisodeEvent(header=events.header(), episode_id="ep-h", kind=EpisodeEventKind.STARTED, task="t")
    )
    await asyncio.sleep(0.3)
    pub.put(chunk_now(pub, (await cell.latest()).header.stamp_ns, n=150))  # 5 s of motion along y
    await asyncio.sleep(0.4)
    state = await cell.latest()
    assert state.mode is ControlMode.CHUNK and state.applied_linear_mps[1] > 0.04, "positive control"
    await cell.authority("teleop")
    await asyncio.sleep(0.3)
    state = await cell.latest()
    assert state.mode is ControlMode.HOLD and state.authority == "teleop"
    assert max(abs(v) for v in state.applied_linear_mps) < 1e-6, "the policy's chunk stopped at the hand-over"
    pub.put(chunk_now(pub, state.header.stamp_ns, n=30))
    await cell.stream_twist((0.05, 0.0, 0.0), 0.4)
    state = await cell.latest()
    assert state.mode is ControlMode.TWIST and state.applied_linear_mps[0] == pytest.approx(0.05, abs=1e-6)
    assert abs(state.applied_linear_mps[1]) < 1e-6, "the chunk sent under teleop was refused"
    metrics = (await cell.http("GET", "/metrics")).text
    assert re.search(r'vlacell_robot_chunks_refused_total\{[^}]*reason="teleop"\} 1', metrics)
    assert re.search(r'vlacell_robot_authority\{[^}]*authority="teleop"\} 1', metrics)
    await cell.authority("policy")
    await asyncio.sleep(0.3)
    state = await cell.latest()
    assert state.mode is ControlMode.HOLD and max(abs(v) for v in state.applied_linear_mps) < 1e-6
    assert (await cell.http("POST", "/authority", json={"authority": "console"})).status_code == 422
    events.put(EpisodeEvent(header=events.header(), episode_id="ep-h", kind=EpisodeEventKind.STOPPED))


async def test_a_pose_target_outside_the_workspace_is_refused_with_the_reason_published(cell: Cell) -> None:
    """Hostile but valid: a well-formed target 1.5 m away is refused (not driven to the workspace wall); the
    reason shows in robot.state; the same command inside the workspace moves the arm (positive control)."""
    await cell.authority("teleop")
    start = await cell.latest()
    pose = cell.bus.publisher(topic("robot.pose"))
    await pose.wait_matched(timeout_s=10)
    quat = start.tcp_orientation_xyzw
    pose.put(PoseCommand(header=pose.header(), position_m=(1.5, 0.0, 0.35), orientation_xyzw=quat))
    await asyncio.sleep(0.4)
    state = await cell.latest()
    assert state.mode is not ControlMode.POSE and max(abs(v) for v in state.applied_linear_mps) < 1e-6
    assert any("outside the workspace (x +1.500 m" in r for r in state.safety_reasons), state.safety_reasons
    metrics = (await cell.http("GET", "/metrics")).text
    assert re.search(r'vlacell_robot_targets_refused_total\{[^}]*kind="pose"\} 1', metrics)
    target = (start.tcp_position_m[0] + 0.03, start.tcp_position_m[1], start.tcp_position_m[2])
    pose.put(PoseCommand(header=pose.header(), position_m=target, orientation_xyzw=quat))
    await asyncio.sleep(0.3)
    moving = await cell.latest()
    assert moving.mode is ControlMode.POSE and moving.applied_linear_mps[0] > 0.0


async def test_twin_publishes_cameras_scene_and_task(cell: Cell) -> None:
    frames = cell.bus.subscribe(topic("camera.device"), depth=8)
    scene = cell.bus.subscribe(topic("sim.scene"))
    task = cell.bus.subscribe(topic("sim.task"))
    seen: dict[str, Any] = {}
    deadline = time.monotonic() + 10
    while len(seen) < 3 and time.monotonic() < deadline:
        frame = (await asyncio.wait_for(frames.get(), 5)).message
        seen[frame.camera] = frame
    assert set(seen) == {"top", "side", "wrist"}
    for frame in seen.values():
        assert frame.pixels is not None and frame.pixels.shape == (256, 256, 3)
        assert frame.pixels.std() > 1.0
    objects = (await asyncio.wait_for(scene.get(), 5)).message.objects
    assert {o.name for o in objects} == {"cube_green", "box"}
    status = (await asyncio.wait_for(task.get(), 5)).message
    assert status.grasped == {"green": False} and status.in_box == {"green": False}


async def test_scenario_reset_and_validation(cell: Cell) -> None:
    scenario = (await cell.http("GET", "/scenario")).json()
    scenario["cubes"][0]["color"] = "orange"
    response = await cell.http("POST", "/reset", json={"scenario": scenario})
    assert response.status_code == 200, response.text
    assert (await cell.http("GET", "/scenario")).json()["cubes"][0]["color"] == "orange"
    scenario["cubes"][0]["position_m"] = [5.0, 5.0]
    bad = await cell.http("POST", "/reset", json={"scenario": scenario})
    assert bad.status_code == 422 and "table" in bad.text
    assert (await cell.http("POST", "/estop", json={"reason": ""})).status_code == 422
    drawn = await cell.http("POST", "/reset", json={"random": {"seed": 7, "n_cubes": 2}})
    again = await cell.http("POST", "/reset", json={"random": {"seed": 7, "n_cubes": 2}})
    assert drawn.status_code == 200 and drawn.json() == again.json(), "same seed, same scenario"
    assert len(drawn.json()["scenario"]["cubes"]) == 2 and drawn.json()["scenario"]["seed"] == 7
    wrong = await cell.http("POST", "/reset", json={"random": {"seed": 7, "cube_colors": ["purple"]}})
    assert wrong.status_code == 422


async def test_episode_events_reset_the_twin_and_hold_the_arm(cell: Cell) -> None:
    events = cell.bus.publisher(topic("episode.events"))
    await asyncio.sleep(0.3)
    events.put(EpisodeEvent(header=events.header(), episode_id="ep-a", kind=EpisodeEventKind.STARTED, task="t",
                            scenario=ScenarioRequest(random=RandomScenario(seed=11, n_cubes=2))))  # fmt: skip
    for _ in range(50):
        scenario = (await cell.http("GET", "/scenario")).json()
        if scenario.get("seed") == 11:
            break
        await asyncio.sleep(0.1)
    assert scenario["seed"] == 11 and len(scenario["cubes"]) == 2
    await cell.authority("teleop")
    await cell.stream_twist((0.05, 0.0, 0.0), 0.3)  # moving: the stop event must take the arm to a hold
    events.put(EpisodeEvent(header=events.header(), episode_id="ep-a", kind=EpisodeEventKind.STOPPED))
    await asyncio.sleep(0.5)
    state = await cell.latest()
    assert state.mode is ControlMode.HOLD and max(abs(v) for v in state.applied_linear_mps) < 1e-6
    # a malformed scenario never reaches the twin (the event is rejected as it is decoded); the robot keeps
    # running on the current scene
    bad = ScenarioRequest.model_construct(
        random=RandomScenario.model_construct(
            seed=1,
            n_cubes=1,
            cube_colors=("purple",),  # type: ignore[arg-type]
            box_color=None,
            box_shape=None,
            start_jitter_rad=0.1,
        )
    )
    raw = cell.bus.raw_publisher(events.key)
    poison = EpisodeEvent.model_construct(
        header=events.header(),
        episode_id="ep-b",
        kind=EpisodeEventKind.STARTED,
        task="",
        outcome=None,
        scenario=bad,
    )
    raw.put(encode(poison), encoding_of(EpisodeEvent))
    for _ in range(50):
        rejections = (await cell.http("GET", "/readyz")).json()["rejections"]
        if rejections:
            break
        await asyncio.sleep(0.1)
    assert "cube_colors" in next(iter(rejections.values()))["last"]
    assert (await cell.http("GET", "/scenario")).json()["seed"] == 11
    assert (await cell.http("GET", "/healthz")).status_code == 200


async def test_the_robot_announces_its_action_mapping_and_refuses_chunks_it_can_never_apply(
    cell: Cell,
) -> None:
    infos = cell.bus.subscribe(topic("robot.info"))
    info = (await asyncio.wait_for(infos.get(), 5)).message  # about once a second
    assert info.backend == "mujoco" and info.action_names[0] == "linear_x.vel"
    assert info.action_mapping.linear_scale_mps > 0 and info.control_period_s > 0
    pub = cell.bus.publisher(topic("policy.actions"))
    events = cell.bus.publisher(topic("episode.events"))
    await pub.wait_matched(timeout_s=10)
    while infos.get_nowait() is not None:
        pass
    events.put(
        EpisodeEvent(header=events.header(), episode_id="ep-p", kind=EpisodeEventKind.STARTED, task="t")
    )
    at_start = (await asyncio.wait_for(infos.get(), 0.8)).message  # at once, not at the next second
    assert at_start.action_mapping == info.action_mapping
    await asyncio.sleep(0.3)
    for _ in range(3):  # 10-step chunks (333 ms) that took 600 ms to compute: all in the past on arrival
        observed = (await cell.latest()).header.stamp_ns
        await asyncio.sleep(0.6)
        pub.put(chunk_now(pub, observed, n=10))
    await asyncio.sleep(0.2)
    ready = await cell.http("GET", "/readyz")
    assert ready.status_code == 503 and "in the past on arrival" in ready.text
    metrics = (await cell.http("GET", "/metrics")).text
    dropped = next(
        line for line in metrics.splitlines() if line.startswith("vlacell_robot_steps_dropped_total")
    )
    assert float(dropped.rsplit(" ", 1)[1]) >= 30
    assert 'reason="past"} 3' in metrics
    pub.put(chunk_now(pub, (await cell.latest()).header.stamp_ns, n=30))  # a usable chunk: ready again
    await asyncio.sleep(0.3)
    assert (await cell.http("GET", "/readyz")).status_code == 200
    events.put(EpisodeEvent(header=events.header(), episode_id="ep-p", kind=EpisodeEventKind.STOPPED))
