"""The robot as a process under attack: poison messages leave it ready and acting, a flood never delays the
e-stop, a chunk outside an episode never moves the arm (see test_service), and queued motion needs its owners."""

from __future__ import annotations

import asyncio
import statistics
import time

import httpx
import numpy as np
import pytest

from tests.services.robot.conftest import Cell, chunk_now
from tests.shared.core.test_hostile import poisons
from vlacell.contracts.messages import (
    ActionChunk,
    ControlMode,
    EpisodeEvent,
    EpisodeEventKind,
    EstopCommand,
    TwistCommand,
    encode,
    encoding_of,
)
from vlacell.contracts.reference import REFERENCE_ACTION_NAMES
from vlacell.contracts.scenario import RandomScenario, ScenarioRequest
from vlacell.contracts.topics import EPISODE_EVENTS, POLICY_ACTIONS, ROBOT_ESTOP, ROBOT_TWIST, topic

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]


def metric_values(text: str, name: str) -> list[float]:
    """Every sample of metric ``name`` in a Prometheus text."""
    return [float(line.rsplit(" ", 1)[1]) for line in text.splitlines() if line.startswith(name + "{")]


async def test_poison_on_every_robot_input_leaves_it_ready_and_acting(cell: Cell) -> None:
    """Among them the three that used to kill a consumer task for good: a deeply nested scenario, a start
    jitter of 1e308, a chunk whose stamps span the int64 range."""
    events = cell.bus.publisher(EPISODE_EVENTS)
    chunks = cell.bus.publisher(POLICY_ACTIONS)
    await chunks.wait_matched(timeout_s=10)
    jitter = ScenarioRequest.model_construct(random=RandomScenario.model_construct(
        seed=1, n_cubes=1, cube_colors=None, box_color=None, box_shape=None, start_jitter_rad=1e308))  # fmt: skip
    bad_event = EpisodeEvent.model_construct(header=events.header(), episode_id="ep-x", kind=EpisodeEventKind.STARTED,
                                             task="", outcome=None, scenario=jitter)  # fmt: skip
    good_chunk = chunk_now(chunks, (await cell.latest()).header.stamp_ns)
    good_twist = TwistCommand(
        header=events.header(), linear_mps=(0.0, 0.0, 0.0), angular_radps=(0.0, 0.0, 0.0)
    )
    sent = 0
    for name, good in (
        ("episode.events", bad_event),
        ("policy.actions", good_chunk),
        ("robot.twist", good_twist),
    ):
        raw = cell.bus.raw_publisher(topic(name).key(cell.bus.cell))
        table = poisons(topic(name), good)
        if name == "episode.events":
            table["jitter-1e308"] = (encode(bad_event), encoding_of(EpisodeEvent))
        for payload, encoding in table.values():
            raw.put(payload, encoding)
            sent += 1
    await asyncio.sleep(1.0)
    ready = await cell.http("GET", "/readyz")
    assert ready.status_code == 200, ready.text
    rejected = sum(v["count"] for v in ready.json()["rejections"].values())
    assert rejected == sent, f"{rejected} of {sent} poison payloads counted as rejected"
    # ... and it still acts on the next good messages: an episode, a chunk that moves the arm
    events.put(EpisodeEvent(header=events.header(), episode_id="ep-good", kind=EpisodeEventKind.STARTED, task="t",
                            scenario=ScenarioRequest(random=RandomScenario(seed=5))))  # fmt: skip
    await asyncio.sleep(0.5)
    assert (await cell.http("GET", "/scenario")).json()["seed"] == 5
    chunks.put(chunk_now(chunks, (await cell.latest()).header.stamp_ns))
    await asyncio.sleep(0.4)
    state = await cell.latest()
    assert state.mode is ControlMode.CHUNK and state.applied_linear_mps[1] == pytest.approx(0.05, abs=1e-6)
    metrics = (await cell.http("GET", "/metrics")).text
    assert metric_values(metrics, "vlacell_service_handler_errors_total") == [], (
        "refused at decode, not in a handler"
    )
    events.put(EpisodeEvent(header=events.header(), episode_id="ep-good", kind=EpisodeEventKind.STOPPED))


async def test_estop_answers_within_50_ms_while_the_robot_is_flooded(cell: Cell) -> None:
    """200,000-step chunks (7 MB each, refused as they are decoded) and teleop twists as fast as this process can
    send them; meanwhile ``POST /estop`` and the bus e-stop are timed."""
    chunks = cell.bus.publisher(POLICY_ACTIONS)
    twists = cell.bus.publisher(ROBOT_TWIST)
    estop = cell.bus.publisher(ROBOT_ESTOP)
    await chunks.wait_matched(timeout_s=10)
    stamp = (await cell.latest()).header.stamp_ns
    n = 200_000
    huge = ActionChunk.model_construct(
        header=chunks.header(), observation_stamp_ns=stamp, action_names=REFERENCE_ACTION_NAMES,
        target_stamps_ns=stamp + np.arange(1, n + 1, dtype=np.int64) * 1_000_000,
        actions=np.zeros((n, 7), np.float32))  # fmt: skip
    huge_wire = encode(huge)
    assert len(huge_wire) > 7_000_000
    raw_chunks = cell.bus.raw_publisher(chunks.key)
    stop = asyncio.Event()

    async def flood() -> int:
        count = 0
        while not stop.is_set():
            await asyncio.to_thread(raw_chunks.put, huge_wire, encoding_of(ActionChunk))
            for _ in range(20):
                twists.put(TwistCommand(header=twists.header(), linear_mps=(0.01, 0.0, 0.0),
                                        angular_radps=(0.0, 0.0, 0.0)))  # fmt: skip
            count += 1
            await asyncio.sleep(0)
        return count

    flooding = asyncio.create_task(flood())
    times_ms: list[float] = []
    try:
        await asyncio.sleep(1.0)  # the flood is on
        async with httpx.AsyncClient(base_url=cell.url, timeout=5) as client:
            for _ in range(10):
                t0 = time.perf_counter()
                response = await client.post("/estop", json={"reason": "flood test"})
                times_ms.append((time.perf_counter() - t0) * 1000)
                assert response.status_code == 200
                assert (await client.post("/estop/reset")).status_code == 200
                await asyncio.sleep(0.1)
            # the bus e-stop, timed to the first robot state that shows it latched
            t0 = time.perf_counter()
            estop.put(EstopCommand(header=estop.header(), reason="bus flood test"))
            while not (await cell.latest()).estop_latched:
                assert time.perf_counter() - t0 < 2.0, "the bus e-stop never latched"
            bus_ms = (time.perf_counter() - t0) * 1000
            state = await cell.latest()
            assert state.mode is ControlMode.ESTOP and "bus flood test" in " ".join(state.safety_reasons)
            assert (await client.post("/estop/reset")).status_code == 200
    finally:
        stop.set()
        sent = await flooding
    assert sent >= 3, f"the flood sent only {sent} huge chunks"
    worst, median = max(times_ms), statistics.median(times_ms)
    assert worst < 50, f"POST /estop took {worst:.1f} ms at worst (median {median:.1f})"
    assert bus_ms < 100, f"the bus e-stop took {bus_ms:.0f} ms to show in the robot state"
    ready = await cell.http("GET", "/readyz")
    assert ready.status_code == 200, ready.text
    huge_rejected = [r for k, r in ready.json()["rejections"].items() if k.endswith("/policy/actions")]
    assert (
        huge_rejected
        and huge_rejected[0]["count"] == sent
        and "at most 1000 steps" in huge_rejected[0]["last"]
    )


async def test_the_arm_holds_when_the_chunks_publisher_vanishes(cell: Cell) -> None:
    """Queued motion belongs to a live policy: a publisher that vanishes mid-chunk leaves the arm holding."""
    from vlacell.core.bus import Bus
    from vlacell.core.settings import BusSettings

    endpoint = cell.bus.settings.listen[0]
    policy = Bus(
        BusSettings(connect=(endpoint,), multicast_scouting=False), cell=cell.bus.cell, service="policy"
    )
    await policy.open()
    events = cell.bus.publisher(EPISODE_EVENTS)
    try:
        events.put(
            EpisodeEvent(header=events.header(), episode_id="ep-v", kind=EpisodeEventKind.STARTED, task="t")
        )
        pub = policy.publisher(POLICY_ACTIONS)
        await pub.wait_matched(timeout_s=10)
        await asyncio.sleep(0.3)
        pub.put(chunk_now(pub, (await cell.latest()).header.stamp_ns, n=150))  # 5 s of motion queued
        await asyncio.sleep(0.3)
        assert (await cell.latest()).mode is ControlMode.CHUNK
    finally:
        t0 = time.perf_counter()
        await policy.close()
    while (await cell.latest()).mode is ControlMode.CHUNK:
        assert time.perf_counter() - t0 < 2.0, "the arm kept running the vanished policy's chunk"
    held_ms = (time.perf_counter() - t0) * 1000
    state = await cell.latest()
    assert state.mode is ControlMode.HOLD and held_ms < 500, held_ms
    events.put(EpisodeEvent(header=events.header(), episode_id="ep-v", kind=EpisodeEventKind.STOPPED))
