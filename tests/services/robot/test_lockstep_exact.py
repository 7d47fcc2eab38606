"""Exact lockstep on the twin, as a process on real Zenoh: every chunk request holds the cell's time at its stamp
until the answer is queued, the cameras are rendered at that instant, an answer from an older observation or no
request at all is refused (and the time stays held), and the answer is queued as if it came the latency budget
later."""

from __future__ import annotations

import asyncio
import re
import time
from collections.abc import AsyncIterator

import numpy as np
import pytest

from tests.conftest import Processes
from tests.services.robot.conftest import Cell, robot_process
from vlacell.contracts.messages import ActionChunk, ChunkRequest, EpisodeEvent, EpisodeEventKind
from vlacell.contracts.reference import REFERENCE_ACTION_NAMES
from vlacell.contracts.scenario import RandomScenario, ScenarioRequest
from vlacell.contracts.topics import topic
from vlacell.core.bus import Publisher, Subscription

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

STEP_NS = 100_000_000  # 10 Hz chunk steps
BUDGET_MS = 250  # the latency every chunk is given: its first step (100 ms) is past when it is queued


@pytest.fixture
async def exact(endpoint: str, request: pytest.FixtureRequest, processes: Processes) -> AsyncIterator[Cell]:
    """A robot in exact lockstep (``cell`` here is the robot conftest's running robot, not a name)."""
    cell = "x" + str(abs(hash(request.node.nodeid)) % 10**8)
    args = ("--lockstep", "--no-realtime", "--lockstep-exact", "--lockstep-budget-ms", str(BUDGET_MS))
    async with robot_process(endpoint, cell, processes, *args) as c:
        yield c


async def first_exact_request(cell: Cell, requests: Subscription[ChunkRequest], seed: int) -> ChunkRequest:
    """Start an episode on a random scene and return its first exact request."""
    events = cell.bus.publisher(topic("episode.events"))
    scenario = ScenarioRequest(random=RandomScenario(seed=seed, n_cubes=1))
    events.put(EpisodeEvent(header=events.header(), episode_id=f"ep-{seed}", kind=EpisodeEventKind.STARTED,
                            task="t", scenario=scenario))  # fmt: skip
    request = await next_request(requests)
    while not request.observe_at_stamp:  # (a request from before the episode, if the twin asked one)
        request = await next_request(requests)
    return request


def answer(pub: Publisher[ActionChunk], observation_ns: int, n: int = 20) -> ActionChunk:
    """``n`` steps of a third of the speed scale along y, one step period apart after ``observation_ns``."""
    stamps = observation_ns + np.arange(1, n + 1, dtype=np.int64) * STEP_NS
    actions = np.tile(np.array([0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0], np.float32), (n, 1))
    return ActionChunk(header=pub.header(), observation_stamp_ns=observation_ns,
                       action_names=REFERENCE_ACTION_NAMES, target_stamps_ns=stamps, actions=actions)  # fmt: skip


async def next_request(requests: Subscription[ChunkRequest]) -> ChunkRequest:
    return (await asyncio.wait_for(requests.get(), 10)).message


async def held_at(cell: Cell, stamp_ns: int, seconds: float = 0.4) -> bool:
    """Whether the cell's time stays at ``stamp_ns`` for ``seconds`` of host time (the held twin re-publishes its
    state at that stamp)."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if (await cell.latest()).header.stamp_ns != stamp_ns:
            return False
    return True


async def refusals(cell: Cell) -> str:
    return (await cell.http("GET", "/metrics")).text


async def test_every_request_holds_the_time_until_its_answer(exact: Cell) -> None:
    requests = exact.bus.subscribe(topic("robot.chunk_request"), depth=64)
    frames = exact.bus.subscribe(topic("camera.device"), depth=64)
    pub = exact.bus.publisher(topic("policy.actions"))
    await pub.wait_matched(timeout_s=10)
    at = (await first_exact_request(exact, requests, seed=3)).header.stamp_ns
    # the cameras were rendered at the request's instant: the observation its answer is computed from
    cameras: set[str] = set()
    while cameras != {"top", "side", "wrist"}:
        frame = (await asyncio.wait_for(frames.get(), 10)).message
        if frame.header.stamp_ns == at:
            cameras.add(frame.camera)
    assert await held_at(exact, at), "the twin holds its time at the request"

    # computed from an older observation (here: before the scene reset, the episode's first request): refused,
    # the time stays held
    pub.put(answer(pub, at - 1))
    pub.put(answer(pub, at - 5_000_000))
    await asyncio.sleep(0.3)
    assert await held_at(exact, at)

    pub.put(answer(pub, at))  # the answer: the time goes on, and the arm follows the chunk
    state = await exact.latest()
    while state.applied_observation_stamp_ns != at:
        state = await exact.latest()
    assert state.header.stamp_ns > at and state.applied_linear_mps[1] > 0.0
    metrics = await refusals(exact)
    # queued as if it came 250 ms after the request: its first step (at +100 ms) was past, the rest ran
    assert re.search(r"vlacell_robot_steps_dropped_total(\{[^}]*\})? 1\n", metrics), [
        line for line in metrics.splitlines() if "dropped" in line
    ]

    second = await next_request(requests)  # the next request, once half the chunk is left, holds again
    while second.header.stamp_ns == at:  # (re-asks of the first while it was held: the same instant)
        second = await next_request(requests)
    assert second.observe_at_stamp and second.header.stamp_ns > at and second.last_chunk_stamp_ns == at
    assert await held_at(exact, second.header.stamp_ns)
    pub.put(answer(pub, second.header.stamp_ns - STEP_NS))  # an older observation again: still held
    assert await held_at(exact, second.header.stamp_ns)
    metrics = await refusals(exact)
    assert re.search(r'vlacell_robot_chunks_refused_total\{[^}]*reason="before_request"[^}]*\} 1', metrics), [
        line for line in metrics.splitlines() if "refused" in line
    ]
    pub.put(answer(pub, second.header.stamp_ns))
    state = await exact.latest()
    while state.header.stamp_ns == second.header.stamp_ns:
        state = await exact.latest()
    assert state.header.stamp_ns > second.header.stamp_ns, "the positive control: answered, the time goes on"


async def test_a_chunk_nobody_asked_for_is_refused(exact: Cell) -> None:
    info = exact.bus.subscribe(topic("robot.info"), depth=4)
    assert (await asyncio.wait_for(info.get(), 10)).message.lockstep_exact, (
        "the policy learns it from robot.info"
    )
    requests = exact.bus.subscribe(topic("robot.chunk_request"), depth=64)
    pub = exact.bus.publisher(topic("policy.actions"))
    await pub.wait_matched(timeout_s=10)
    at = (await first_exact_request(exact, requests, seed=4)).header.stamp_ns
    pub.put(answer(pub, at))
    state = await exact.latest()
    while state.applied_observation_stamp_ns != at:
        state = await exact.latest()
    # running the answer, no request stands: a chunk now (however fresh) would land at a time the host chose
    pub.put(answer(pub, state.header.stamp_ns))
    for _ in range(50):
        if 'reason="unrequested"' in (metrics := await refusals(exact)):
            break
        await asyncio.sleep(0.1)
    assert re.search(r'vlacell_robot_chunks_refused_total\{[^}]*reason="unrequested"[^}]*\} 1', metrics), [
        line for line in metrics.splitlines() if "refused" in line
    ]
