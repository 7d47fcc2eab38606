"""Replay of a recording onto real Zenoh (loopback): timing at 1x, rate, filters, offset, loop, evaluation."""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import time
from collections.abc import AsyncIterator
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import Processes, connector, listener
from vlacell.contracts.messages import (
    CameraFrame,
    ControlMode,
    FrameSet,
    Header,
    Message,
    ObjectPose,
    PixelFormat,
    RobotState,
    SceneState,
    encode,
    encoding_of,
)
from vlacell.contracts.topics import TOPICS, KeyFilter
from vlacell.core.bus import Bus
from vlacell.core.runtime import ServiceRuntime, running
from vlacell.mcap.reader import open_episode
from vlacell.mcap.writer import EpisodeWriter
from vlacell.policy.service import PolicyService
from vlacell.policy.settings import PolicySettings
from vlacell.tools.evaluate import run_evaluation
from vlacell.tools.replay import ReplaySettings, filter_patterns, replay, retarget

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

SOURCE = "rec"
T0 = 1_800_000_000_000_000_000
TASK = "Pick up the green cube and put it in the blue box."


def _state(i: int, stamp: int) -> RobotState:
    zeros = (0.0, 0.0, 0.0)
    return RobotState(header=Header(stamp_ns=stamp, seq=i, source="robot", frame_id="base"),
                      joint_positions_rad=(0.0, -1.2, 1.3, -1.7, -1.5, 0.0), joint_velocities_radps=(0.0,) * 6,
                      tcp_position_m=(0.4, 0.0, 0.3 - 0.0001 * i), tcp_orientation_xyzw=(0.0, 1.0, 0.0, 0.0),
                      tcp_linear_mps=zeros, tcp_angular_radps=zeros, gripper_position_m=0.025, mode=ControlMode.CHUNK,
                      applied_linear_mps=(0.0, 0.0, -0.0125), applied_angular_radps=zeros,
                      applied_gripper_position_m=0.025)  # fmt: skip


def _frames(i: int, stamp: int) -> FrameSet:
    rng = np.random.default_rng(i)
    frames = tuple(
        CameraFrame(header=Header(stamp_ns=stamp - 1_000_000, seq=i, source="camera", frame_id=name), camera=name,
                    width_px=32, height_px=24, pixel_format=PixelFormat.RGB8,
                    pixels=rng.integers(0, 256, (24, 32, 3), dtype=np.uint8))
        for name in ("top", "side", "wrist")
    )  # fmt: skip
    return FrameSet(header=Header(stamp_ns=stamp, seq=i, source="camera"), frames=frames, complete=True)


def _scene(i: int, stamp: int) -> SceneState:
    objects = (
        ObjectPose(name="cube_green", kind="cube", color="green", position_m=(0.55, 0.1, 0.025),
                   orientation_xyzw=(0.0, 0.0, 0.0, 1.0)),
        ObjectPose(name="box", kind="box", color="blue", position_m=(0.45, -0.3, 0.0),
                   orientation_xyzw=(0.0, 0.0, 0.0, 1.0)),
    )  # fmt: skip
    return SceneState(header=Header(stamp_ns=stamp, seq=i, source="robot", frame_id="base"), objects=objects)


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """2 s of a cell: robot state at 125 Hz, frame sets at 30 Hz, scene at 10 Hz, irregular log jitter."""
    path = tmp_path_factory.mktemp("replay") / "episode.mcap"
    rng = np.random.default_rng(0)
    items: list[tuple[int, str, Message]] = []
    for i in range(250):
        items.append((T0 + i * 8_000_000, TOPICS["robot.state"].key(SOURCE), _state(i, T0 + i * 8_000_000)))
    for i in range(60):
        stamp = T0 + i * 33_333_333
        if i % 3 == 0:  # the scene first, as in the cell (the twin's ground truth beats the camera pipeline)
            items.append((stamp, TOPICS["sim.scene"].key(SOURCE), _scene(i, stamp)))
        items.append((stamp, TOPICS["camera.frames"].key(SOURCE), _frames(i, stamp)))
    items.sort(key=lambda item: item[0])
    with EpisodeWriter(path) as writer:
        writer.add_metadata("vlacell.episode", {"id": "ep-x", "task": TASK, "cell": SOURCE})
        for stamp, key, message in items:
            jitter = int(rng.integers(1_000_000, 3_000_000))
            writer.write(key, encode(message), encoding_of(type(message)), stamp + jitter)
    return path


@pytest.fixture
async def buses(endpoint: str, cell: str) -> AsyncIterator[tuple[Bus, Bus]]:
    sender = Bus(listener(endpoint), cell=cell, service="replay")
    receiver = Bus(connector(endpoint), cell=cell, service="listener")
    await sender.open()
    await receiver.open()
    try:
        yield sender, receiver
    finally:
        await receiver.close()
        await sender.close()


def test_keys_move_to_the_target_cell() -> None:
    assert retarget("vlacell/rec/robot/state", "lab2") == "vlacell/lab2/robot/state"
    with pytest.raises(ValueError, match="not a vlacell key"):
        retarget("other/rec/robot/state", "lab2")


async def test_replay_at_1x_keeps_the_original_spacing(
    endpoint: str, cell: str, recording: Path, processes: Processes, tmp_path: Path
) -> None:
    """``vlacell replay`` as its own process into a lean receiver process (like a real subscriber)."""
    out = tmp_path / "arrivals.txt"
    key = TOPICS["robot.state"].key(cell)
    receiver, rlog = processes.start("-m", "tests.tools.arrivals", endpoint, cell, key, "250", str(out),
                                     name="arrivals")  # fmt: skip
    deadline = time.monotonic() + 30
    while not out.with_suffix(".ready").exists():
        assert receiver.poll() is None and time.monotonic() < deadline, rlog.read_text()
        await asyncio.sleep(0.1)
    proc, log = processes.start("-m", "vlacell.tools.cli", "replay", str(recording), "--cell", cell, "--bus.connect",
                                endpoint, "--no-bus.multicast-scouting", name="replay")  # fmt: skip
    assert await asyncio.to_thread(proc.wait, 60) == 0, log.read_text()
    assert await asyncio.to_thread(receiver.wait, 30) == 0, rlog.read_text()
    output = log.read_text()
    assert "sent 330 messages on 3 keys" in output, output
    arrivals = [float(line) for line in out.read_text().split()]
    episode = open_episode(recording)
    original = [r.log_time_ns / 1e9 for r in episode.iter_messages(keys=[TOPICS["robot.state"].key(SOURCE)])]
    assert len(arrivals) == len(original) == 250
    # The spacing is kept: the same span and the same gaps, typically. How closely (lateness p99 on an idle
    # machine) is a benchmark's figure (benchmarks/recorder.py), not this test's: under the suite's load a
    # scheduler hiccup of a few ms is not a replay bug.
    span_s, original_span_s = arrivals[-1] - arrivals[0], original[-1] - original[0]
    assert abs(span_s - original_span_s) < 0.05 * original_span_s, (span_s, original_span_s)
    deviation_ms = np.abs(np.diff(arrivals) - np.diff(original)) * 1e3
    assert statistics.median(deviation_ms) < 2.0, f"median {statistics.median(deviation_ms):.2f} ms"
    # A positive control for the assertions above: the same arrivals against an even 30 ms spacing fail them.
    even = np.arange(len(arrivals)) * 0.030
    assert statistics.median(np.abs(np.diff(arrivals) - np.diff(even)) * 1e3) >= 2.0


async def test_rate_filter_offset_and_loop(buses: tuple[Bus, Bus], recording: Path) -> None:
    sender, receiver = buses
    counts: dict[str, int] = {}
    receiver.subscribe_raw(
        f"vlacell/{receiver.cell}/**", callback=lambda s: counts.__setitem__(s.key, counts.get(s.key, 0) + 1)
    )
    await asyncio.sleep(0.5)
    keep = KeyFilter(filter_patterns(sender.cell, ["robot.state"]), [])
    started = time.perf_counter()
    stats = await replay(open_episode(recording), sender, rate=4.0, keep=keep, start_offset_s=1.0, loop=True,
                         max_loops=2)  # fmt: skip
    elapsed = time.perf_counter() - started
    await asyncio.sleep(0.2)
    state_key = TOPICS["robot.state"].key(sender.cell)
    assert stats.loops == 2 and set(stats.sent) == {state_key}
    assert 2 * 120 <= stats.sent[state_key] <= 2 * 127  # the last second, twice
    assert counts == {state_key: stats.sent[state_key]}
    assert 0.2 < max(stats.send_times_s) < 0.4  # each loop: ~1 s of recording at 4x
    assert elapsed < 5.0
    fast = await replay(open_episode(recording), sender, rate=None)
    assert fast.total == 330 and fast.elapsed_s < 2.0


async def test_evaluation_compares_predicted_with_recorded_actions(
    endpoint: str, cell: str, recording: Path, tmp_path: Path
) -> None:
    policy = PolicyService(PolicySettings(cell=cell, bus=listener(endpoint), http_port=0))
    async with running(ServiceRuntime(policy, policy.settings)):
        settings = ReplaySettings(cell=cell, bus=connector(endpoint))
        args = argparse.Namespace(file=recording, report=tmp_path / "eval.json", query_every_s=0.5, timeout_s=20.0,
                                  linear_scale_mps=0.15, angular_scale_radps=0.25)  # fmt: skip
        assert await run_evaluation(open_episode(recording), None, settings, args) == 0
    report = json.loads((tmp_path / "eval.json").read_text())
    assert report["task"] == TASK and report["queries"] >= 3 and report["unanswered"] == 0
    summary = report["summary"]
    assert set(summary["per_dimension"]) == {"linear_x.vel", "linear_y.vel", "linear_z.vel", "angular_x.vel",
                                             "angular_y.vel", "angular_z.vel", "gripper.pos"}  # fmt: skip
    assert summary["steps_compared"] > 10 and np.isfinite(summary["mae"])
    first = report["per_query"][0]
    assert len(first["predicted"]) == len(first["recorded"]) == len(first["steps"])
    # the recorded twist is -0.0125 m/s down = -1/12 of the 0.15 m/s scale
    assert all(abs(r[2] + 1 / 12) < 1e-5 for r in first["recorded"])
