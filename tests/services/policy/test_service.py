"""The policy service in this process on the in-memory network: a tiny SmolVLA checkpoint (or the scripted expert)
as its runner."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import httpx
import numpy as np
import pytest

from tests.harness.inproc import in_process
from tests.services.policy.constants import CHUNK as TINY_CHUNK
from tests.services.policy.constants import TASK
from vlacell.contracts.messages import (
    ActionChunk,
    CameraFrame,
    ChunkRequest,
    ControlMode,
    EpisodeEvent,
    EpisodeEventKind,
    FrameSet,
    ObjectPose,
    Observation,
    PixelFormat,
    RobotInfo,
    RobotState,
    SceneState,
)
from vlacell.contracts.reference import REFERENCE_ACTION_NAMES, ActionMapping
from vlacell.contracts.topics import POLICY_ACTIONS, POLICY_OBSERVATIONS, ROBOT_INFO, topic
from vlacell.core.bus import Bus, Publisher, Subscription
from vlacell.policy.api import make_router
from vlacell.policy.runners.base import PolicyInput, PolicyOutput, PolicyRunner
from vlacell.policy.service import UNUSABLE_CHUNKS_UNREADY, PolicyService, in_daemon_thread
from vlacell.policy.settings import PolicySettings

if TYPE_CHECKING:
    from tests.services.policy.tiny_models import TinyCheckpoint

pytestmark = [pytest.mark.timeout(240)]

CHUNK = TINY_CHUNK
CAMERAS = ("top", "side", "wrist")


@dataclass
class Harness:
    """The test's side of the bus: publishes inputs, receives chunks and observations."""

    bus: Bus
    service: PolicyService
    client: httpx.AsyncClient
    pubs: dict[str, Publisher[Any]]
    chunks: Subscription[ActionChunk]
    observations: Subscription[Observation]

    def inputs(self, *, frame_age_ms: float = 0.0, drop: str | None = None) -> int:
        """Publish a frame set (``drop``: leave that camera out, incomplete) and a robot state; the set's stamp."""
        now = time.time_ns()
        stamp = now - int(frame_age_ms * 1e6)
        frames = self.pubs["frames"]
        rng = np.random.default_rng(stamp % 2**32)
        cams = tuple(
            CameraFrame(header=frames.header(stamp_ns=stamp, frame_id=name), camera=name, width_px=64, height_px=48,
                        pixel_format=PixelFormat.RGB8, pixels=rng.integers(0, 256, (48, 64, 3), dtype=np.uint8))
            for name in CAMERAS if name != drop
        )  # fmt: skip
        missing = {drop: "stale: last frame 412 ms old"} if drop else {}
        frames.put(
            FrameSet(header=frames.header(stamp_ns=stamp), frames=cams, complete=not missing, missing=missing)
        )
        state = self.pubs["state"]
        state.put(RobotState(header=state.header(stamp_ns=now, frame_id="base"), joint_positions_rad=(0.0,) * 6,
                             joint_velocities_radps=(0.0,) * 6, tcp_position_m=(0.4, 0.1, 0.3),
                             tcp_orientation_xyzw=(0.0, 1.0, 0.0, 0.0), tcp_linear_mps=(0.0, 0.0, 0.0),
                             tcp_angular_radps=(0.0, 0.0, 0.0), gripper_position_m=0.02, mode=ControlMode.HOLD,
                             applied_linear_mps=(0.0, 0.0, 0.0), applied_angular_radps=(0.0, 0.0, 0.0)))  # fmt: skip
        return stamp

    async def settle(self) -> None:
        """Let the service's tasks see what was just published (its latest-wins inputs already hold it)."""
        await asyncio.sleep(0.01)

    def request(self) -> None:
        pub = self.pubs["request"]
        pub.put(ChunkRequest(header=pub.header(), remaining_steps=0, remaining_s=0.0, last_chunk_stamp_ns=0))

    def episode(self, kind: EpisodeEventKind) -> None:
        pub = self.pubs["episode"]
        pub.put(EpisodeEvent(header=pub.header(), episode_id="ep1", kind=kind, task=TASK))

    async def chunk(self, timeout_s: float = 60.0) -> ActionChunk:
        return (await asyncio.wait_for(self.chunks.get(), timeout_s)).message

    async def no_chunk(self, wait_s: float = 1.5) -> None:
        await asyncio.sleep(wait_s)
        assert self.chunks.get_nowait() is None


@contextlib.asynccontextmanager
async def make_harness(settings: PolicySettings) -> AsyncIterator[Harness]:
    service = PolicyService(settings)
    async with in_process(service, settings, make_router(service)) as cell:
        bus = cell.bus
        pubs = {name: bus.publisher(topic(key)) for name, key in (
            ("frames", "camera.frames"), ("state", "robot.state"), ("request", "robot.chunk_request"),
            ("episode", "episode.events"), ("scene", "sim.scene"))}  # fmt: skip
        chunks = bus.subscribe(POLICY_ACTIONS)
        observations = bus.subscribe(POLICY_OBSERVATIONS, depth=8)
        yield Harness(bus, service, cell.client, pubs, chunks, observations)


@pytest.fixture
async def harness(cell: str, smolvla: TinyCheckpoint) -> AsyncIterator[Harness]:
    settings = PolicySettings(cell=cell, http_port=0, policy_path=smolvla.path)
    async with make_harness(settings) as h:
        yield h


def check_chunk(chunk: ActionChunk, stamp: int) -> None:
    assert chunk.header.source == "policy"
    assert chunk.observation_stamp_ns == stamp
    assert chunk.actions.shape == (CHUNK, len(REFERENCE_ACTION_NAMES))
    assert chunk.action_names == REFERENCE_ACTION_NAMES
    steps = np.diff(np.concatenate([[stamp], chunk.target_stamps_ns]))
    assert steps.min() > 0 and steps.max() - steps.min() <= 1  # one step period apart, from the stamp on
    timing = chunk.timing  # the chain's policy stamps: frame set -> observation -> inference -> publish
    assert timing is not None and timing.frameset_stamp_ns == stamp  # the harness stamps its sets so
    assert stamp <= timing.observation_ns <= timing.inference_start_ns < timing.inference_end_ns
    assert timing.inference_end_ns <= chunk.header.stamp_ns


@pytest.mark.lerobot
@pytest.mark.usefixtures("one_torch_thread")
async def test_chunks_follow_the_episode_and_bad_observations_are_rejected(harness: Harness) -> None:
    harness.inputs()
    await harness.settle()
    harness.request()
    await harness.no_chunk()  # no episode yet
    assert harness.service.requests == 1 and harness.service.chunks_published == 0

    stamp = harness.inputs()
    await harness.settle()
    harness.episode(EpisodeEventKind.STARTED)  # starting the episode asks for a chunk at once
    chunk = await harness.chunk()
    check_chunk(chunk, stamp)
    assert chunk.timing is not None and chunk.timing.request_ns is None  # the episode start, not a request
    observation = (await asyncio.wait_for(harness.observations.get(), 10)).message
    assert observation.header.stamp_ns == stamp and observation.task == TASK
    assert observation.state.shape == (7,) and len(observation.frames.frames) == 3

    harness.inputs(frame_age_ms=1000)
    await harness.settle()
    harness.request()
    await harness.no_chunk()
    assert harness.service.rejections["stale"] == 1

    harness.inputs(drop="wrist")
    await harness.settle()
    harness.request()
    await harness.no_chunk()
    assert harness.service.rejections["incomplete"] == 1

    stamp = harness.inputs()
    # The service kept going, and the request rejected above still stands: the first usable observation answers
    # it without a new request.
    chunk = await harness.chunk()
    check_chunk(chunk, stamp)
    assert chunk.timing is not None and chunk.timing.request_ns is not None  # the standing request's arrival
    assert chunk.timing.request_ns < stamp <= chunk.timing.observation_ns

    metrics = (await harness.client.get("/metrics")).text
    assert 'reason="stale"} 1' in metrics and 'reason="incomplete"} 1' in metrics
    assert "vlacell_policy_chunks_total" in metrics
    for stage, count in (("inference", 2), ("frameset_to_observation", 2), ("request_to_chunk", 1)):
        cell = harness.service.settings.cell
        line = f'vlacell_policy_stage_ms_count{{service="policy",cell="{cell}",stage="{stage}"}}'
        assert f"{line} {count}" in metrics, (
            stage,
            [ln for ln in metrics.splitlines() if "stage_ms_count" in ln],
        )
    info = (await harness.client.get("/info")).json()
    assert info["chunks_published"] == 2 and info["episode"]["task"] == TASK
    assert info["last_rejection"].startswith("incomplete") and info["latency"]["inference"]["last_ms"] > 0
    harness.inputs()
    await asyncio.sleep(0.05)
    ready = await harness.client.get("/readyz")
    assert ready.status_code == 200, ready.text

    harness.episode(EpisodeEventKind.STOPPED)
    await asyncio.sleep(0.3)
    harness.inputs()
    await harness.settle()
    harness.request()
    await harness.no_chunk()
    assert harness.service.chunks_published == 2 and not harness.service.enabled


def test_policy_path_selects_a_lerobot_runner_with_the_mapping(tmp_path: Path) -> None:
    settings = PolicySettings(policy_path=tmp_path)
    assert settings.runner.type == "lerobot" and not settings.uses_scene
    assert settings.runner_mapping().cameras["top"] == "observation.images.camera1"
    assert PolicySettings().runner.type == "scripted" and PolicySettings().uses_scene


async def test_the_scripted_expert_needs_the_scene(cell: str) -> None:
    settings = PolicySettings(cell=cell, http_port=0, retry_interval_ms=100)
    async with make_harness(settings) as harness:
        first = harness.inputs()
        await harness.settle()
        harness.episode(EpisodeEventKind.STARTED)
        await harness.no_chunk(0.6)  # retried, but no scene yet
        assert harness.service.rejections["no_scene"] >= 1
        put_scene(harness)
        stamp = harness.inputs()
        chunk = await harness.chunk(10)  # the retry picks it up without a request
        assert chunk.observation_stamp_ns in (first, stamp)  # whichever frame set was newest
        assert chunk.actions.shape == (15, len(REFERENCE_ACTION_NAMES))
        assert chunk.action_names == REFERENCE_ACTION_NAMES


@pytest.mark.lerobot
@pytest.mark.usefixtures("one_torch_thread")
async def test_a_tiny_act_checkpoint_serves_chunks_through_the_service(
    cell: str, act: TinyCheckpoint
) -> None:
    """The same loading path for another policy type: ACT (15 fps, so steps 1/15 s apart)."""
    settings = PolicySettings(cell=cell, http_port=0, policy_path=act.path)
    async with make_harness(settings) as harness:
        info = (await harness.client.get("/info")).json()
        assert info["runner"]["policy_type"] == "act"
        stamp = harness.inputs()
        await harness.settle()
        harness.episode(EpisodeEventKind.STARTED)
        chunk = await harness.chunk()
        check_chunk(chunk, stamp)
        assert abs(int(chunk.target_stamps_ns[0]) - stamp - round(1e9 / 15)) <= 1
        stamp = harness.inputs()
        await harness.settle()
        harness.request()
        check_chunk(await harness.chunk(), stamp)


def put_scene(harness: Harness) -> None:
    scene = harness.pubs["scene"]
    identity = (0.0, 0.0, 0.0, 1.0)
    scene.put(SceneState(header=scene.header(), objects=(
        ObjectPose(name="cube_green", kind="cube", color="green", position_m=(0.5, 0.2, 0.02),
                   orientation_xyzw=identity),
        ObjectPose(name="box", kind="box", color="blue", shape="square", position_m=(0.62, 0.38, 0.0),
                   orientation_xyzw=identity))))  # fmt: skip


def robot_info(harness: Harness, mapping: ActionMapping) -> None:
    pub = harness.bus.publisher(ROBOT_INFO)
    pub.put(RobotInfo(header=pub.header(), backend="mujoco", action_mapping=mapping,
                      action_names=REFERENCE_ACTION_NAMES, control_period_s=0.008))  # fmt: skip


async def test_a_robot_that_scales_actions_otherwise_gets_no_chunks_and_the_service_says_why(
    cell: str,
) -> None:
    """The scripted expert normalises with 0.15 m/s; a robot announcing 0.05 m/s would move 3x too slowly."""
    settings = PolicySettings(cell=cell, http_port=0, retry_interval_ms=100)
    async with make_harness(settings) as harness:
        put_scene(harness)
        robot_info(harness, ActionMapping(linear_scale_mps=0.05))
        await asyncio.sleep(0.1)
        harness.inputs()
        await harness.settle()
        harness.episode(EpisodeEventKind.STARTED)
        await harness.no_chunk(0.6)
        assert harness.service.rejections["action_mapping"] >= 1
        ready = await harness.client.get("/readyz")
        assert ready.status_code == 503 and "linear_scale_mps: the robot applies 0.05" in ready.text
        robot_info(harness, ActionMapping(linear_scale_mps=0.15))  # the robot set right: chunks flow
        await asyncio.sleep(0.1)
        harness.inputs()
        chunk = await harness.chunk(10)
        assert chunk.actions.shape[0] == 15
        assert (await harness.client.get("/readyz")).status_code == 200


async def test_a_configured_robot_mapping_that_differs_refuses_to_start(cell: str) -> None:
    settings = PolicySettings(
        cell=cell, http_port=0, robot_action_mapping=ActionMapping(linear_scale_mps=0.05)
    )
    with pytest.raises(
        RuntimeError, match=r"linear_scale_mps: the robot applies 0\.05, the policy.s actions mean 0\.15"
    ):
        async with make_harness(settings):
            pass
    allowed = settings.model_copy(update={"allow_action_mapping_mismatch": True})
    async with make_harness(allowed) as harness:  # the explicit override serves (logged as an error)
        assert harness.service.loaded


async def test_chunks_that_arrive_after_their_last_step_make_the_service_unready(cell: str) -> None:
    """A random runner with 3-step chunks and 200 ms of added latency: every chunk is over before it is out."""
    runner = {"type": "random", "chunk_size": 3, "step_period_s": 1 / 30}
    settings = PolicySettings(
        cell=cell, http_port=0, runner=runner, added_latency_ms=200.0, retry_interval_ms=50
    )
    async with make_harness(settings) as harness:

        async def stream() -> None:  # the cameras and the robot keep publishing, as in a cell
            while True:
                harness.inputs()
                await asyncio.sleep(0.02)

        streaming = asyncio.create_task(stream())
        try:
            await harness.settle()
            harness.episode(EpisodeEventKind.STARTED)
            for _ in range(UNUSABLE_CHUNKS_UNREADY):
                await harness.chunk(10)
                harness.request()
            await asyncio.sleep(0.3)
            assert harness.service.unusable_chunks >= UNUSABLE_CHUNKS_UNREADY
            ready = await harness.client.get("/readyz")
            assert ready.status_code == 503 and "the robot can apply none of its steps" in ready.text
            assert "vlacell_policy_unusable_chunks_total" in (await harness.client.get("/metrics")).text
        finally:
            streaming.cancel()
    quick = PolicySettings(
        cell=cell, http_port=0, runner={"type": "random", "chunk_size": 30}, retry_interval_ms=50
    )
    async with make_harness(quick) as harness:  # positive control: long chunks, no latency: all usable
        harness.inputs()
        await harness.settle()
        harness.episode(EpisodeEventKind.STARTED)
        await harness.chunk(10)
        assert harness.service.unusable_chunks == 0


class SlowRunner(PolicyRunner):
    """An inference that takes ``seconds`` (a full-size model on a CPU)."""

    def __init__(self, seconds: float) -> None:
        self.seconds, self.started = seconds, 0

    def load(self) -> None:
        pass

    def infer(self, observation: PolicyInput) -> PolicyOutput:
        self.started += 1
        time.sleep(self.seconds)
        return PolicyOutput(np.zeros((10, 7), np.float32), REFERENCE_ACTION_NAMES, 1 / 30)

    def reset(self) -> None:
        pass

    def info(self) -> dict[str, Any]:
        return {"type": "slow"}


async def test_stopping_mid_inference_does_not_wait_for_it(cell: str) -> None:
    runner = SlowRunner(seconds=5.0)
    settings = PolicySettings(cell=cell, http_port=0, runner={"type": "random"})
    service = PolicyService(settings, runner=runner)
    async with in_process(service, settings, make_router(service)) as inproc:
        harness_pub = inproc.bus.publisher(topic("episode.events"))
        harness_pub.put(EpisodeEvent(header=harness_pub.header(), episode_id="e", kind=EpisodeEventKind.STARTED,
                                     task=TASK))  # fmt: skip
        frames, state = (
            inproc.bus.publisher(topic("camera.frames")),
            inproc.bus.publisher(topic("robot.state")),
        )
        h = Harness(inproc.bus, service, inproc.client, {"frames": frames, "state": state},
                    inproc.bus.subscribe(POLICY_ACTIONS), inproc.bus.subscribe(POLICY_OBSERVATIONS))  # fmt: skip
        for _ in range(50):
            h.inputs()
            await asyncio.sleep(0.02)
            if runner.started:
                break
        assert runner.started == 1, "the inference began"
        began = time.monotonic()
    assert time.monotonic() - began < 2.0, "the stop waited for the 5 s inference"


async def test_in_daemon_thread_returns_and_raises() -> None:
    assert await in_daemon_thread(lambda x: x * 2, 21) == 42
    with pytest.raises(ZeroDivisionError):
        await in_daemon_thread(lambda x: 1 / x, 0)


def test_runner_and_mapping_files_configure_the_policy(tmp_path: Path) -> None:
    runner_file = tmp_path / "runner.yaml"
    runner_file.write_text("type: lerobot\npolicy_path: /models/a\nmapping:\n  cameras: {top: observation.images.top}\n"
                           "  state: [pose.x, pose.y, pose.z]\n")  # fmt: skip
    settings = PolicySettings(runner_file=runner_file)
    assert settings.runner.type == "lerobot" and str(settings.runner.policy_path) == "/models/a"  # type: ignore[attr-defined]
    assert settings.runner_mapping().cameras == {"top": "observation.images.top"}
    moved = PolicySettings(runner_file=runner_file, policy_path=tmp_path / "b")
    assert moved.runner.policy_path == tmp_path / "b"  # type: ignore[attr-defined]
    assert moved.runner_mapping().state == ("pose.x", "pose.y", "pose.z")
    mapping_only = PolicySettings(
        mapping_file=runner_file, policy_path=tmp_path / "c"
    )  # a runner file's mapping:
    assert mapping_only.runner_mapping().cameras == {"top": "observation.images.top"}
    (tmp_path / "bad.yaml").write_text("type: lerobot\n")
    with pytest.raises(ValueError, match=r"bad\.yaml: policy_path: Field required"):
        PolicySettings(runner_file=tmp_path / "bad.yaml")
    with pytest.raises(ValueError, match="cannot read"):
        PolicySettings(mapping_file=tmp_path / "missing.yaml")


@pytest.mark.lerobot
@pytest.mark.usefixtures("one_torch_thread")
@pytest.mark.parametrize(
    "wait_ms", [500.0, 0.0], ids=["waits-for-the-next", "positive-control-serves-the-old"]
)
async def test_a_request_waits_for_the_next_frame_set_when_the_newest_is_old(
    cell: str, wait_ms: float
) -> None:
    """The chunk's first step is due one step after its capture: computed from a frame set that arrived a while
    ago, it reaches the robot after that time. So the service takes the next frame set (bounded wait)."""
    settings = PolicySettings(cell=cell, http_port=0, runner={"type": "random", "chunk_size": 30},
                              fresh_frame_wait_ms=wait_ms, retry_interval_ms=5000)  # fmt: skip
    async with make_harness(settings) as harness:
        old = harness.inputs()
        await asyncio.sleep(0.1)  # well past fresh_frame_age_ms
        harness.episode(EpisodeEventKind.STARTED)
        await asyncio.sleep(0.1)
        new = harness.inputs()
        chunk = await harness.chunk(10)
        assert chunk.timing is not None
        if wait_ms:  # the observation was taken after the new frame set, and says so
            assert chunk.observation_stamp_ns == new and harness.service.fresh_waits == 1
            assert chunk.timing.observation_ns >= new and chunk.timing.frameset_stamp_ns == new
        else:
            assert chunk.observation_stamp_ns == old and harness.service.fresh_waits == 0
            assert chunk.timing.observation_ns < new and chunk.timing.frameset_stamp_ns == old
        metrics = (await harness.client.get("/metrics")).text
        name = "vlacell_policy_fresh_frame_waits_total{"
        arrived = [ln for ln in metrics.splitlines() if ln.startswith(name) and 'result="arrived"' in ln]
        assert len(arrived) == 1 and arrived[0].endswith(f" {1 if wait_ms else 0}"), arrived


@pytest.mark.lerobot
@pytest.mark.usefixtures("one_torch_thread")
async def test_the_wait_for_a_fresh_frame_set_is_bounded(cell: str) -> None:
    settings = PolicySettings(cell=cell, http_port=0, runner={"type": "random", "chunk_size": 30},
                              fresh_frame_wait_ms=100.0, retry_interval_ms=5000)  # fmt: skip
    async with make_harness(settings) as harness:
        old = harness.inputs()
        await asyncio.sleep(0.1)
        started = time.monotonic()
        harness.episode(EpisodeEventKind.STARTED)
        chunk = await harness.chunk(10)  # no new frame set comes: the old one is served after the bound
        assert chunk.observation_stamp_ns == old and harness.service.fresh_timeouts == 1
        assert 0.09 < time.monotonic() - started < 2.0


def exact_request(harness: Harness, stamp_ns: int) -> None:
    """The twin in exact lockstep asks: hold at ``stamp_ns``, answer from the observation of that instant."""
    pub = harness.pubs["request"]
    pub.put(ChunkRequest(header=pub.header(stamp_ns=stamp_ns), remaining_steps=0, remaining_s=0.0,
                         last_chunk_stamp_ns=0, observe_at_stamp=True))  # fmt: skip


async def test_an_exact_request_is_answered_from_the_observation_at_its_instant(cell: str) -> None:
    """Frames captured before the request's stamp are not served, however new they arrived; the first set
    captured at or after it is, and nothing else: with no request standing, no chunk goes out."""
    settings = PolicySettings(cell=cell, http_port=0, runner={"type": "random", "chunk_size": 30},
                              retry_interval_ms=50, exact_frame_wait_s=0.4)  # fmt: skip
    async with make_harness(settings) as harness:
        before = harness.inputs()
        # the robot says it runs exact lockstep before any request came: not even a first episode's retry
        # loop sends a chunk unasked
        info = harness.bus.publisher(ROBOT_INFO)
        await info.wait_matched(timeout_s=10)
        info.put(RobotInfo(header=info.header(), backend="mujoco", action_mapping=ActionMapping(),
                           action_names=REFERENCE_ACTION_NAMES, control_period_s=0.008,
                           lockstep_exact=True))  # fmt: skip
        await asyncio.sleep(0.2)
        harness.episode(EpisodeEventKind.STARTED)
        await asyncio.sleep(0.1)
        at = time.time_ns()
        exact_request(harness, at)
        await harness.no_chunk(0.8)  # the newest frames predate the instant: waited, then rejected
        assert harness.service.rejections["no_observation_at_request"] >= 1, harness.service.rejections
        assert before < at
        after = harness.inputs()  # captured after the instant: the answer
        chunk = await harness.chunk(10)
        assert chunk.observation_stamp_ns == after >= at
        harness.inputs()
        await harness.no_chunk(0.5)  # answered: fresh frames alone make no chunk, nor does the retry loop
        exact_request(harness, at)  # a re-ask of the answered instant (it crossed the answer): dropped
        await harness.no_chunk(0.5)
        harness.episode(EpisodeEventKind.STOPPED)
        harness.episode(
            EpisodeEventKind.STARTED
        )  # a new episode with no chunk yet: the retry loop would serve
        harness.inputs()
        await harness.no_chunk(0.5)
        later = time.time_ns()
        exact_request(harness, later)
        newest = harness.inputs()
        chunk = await harness.chunk(10)  # the positive control: a request is answered
        assert chunk.observation_stamp_ns == newest >= later
