"""The robot as a process under attack: poison messages leave it ready and acting, a flood never delays the
e-stop, a chunk outside an episode never moves the arm (see test_service), and queued motion needs its owners."""

from __future__ import annotations

import asyncio
import re
import statistics
import time

import httpx
import pytest

from tests.conftest import Processes
from tests.services.robot.conftest import Cell, chunk_now
from tests.shared.core.test_hostile import poisons
from vlacell.contracts.messages import (
    ControlMode,
    EpisodeEvent,
    EpisodeEventKind,
    EstopCommand,
    TwistCommand,
    encode,
    encoding_of,
)
from vlacell.contracts.scenario import RandomScenario, ScenarioRequest
from vlacell.contracts.topics import EPISODE_EVENTS, POLICY_ACTIONS, ROBOT_ESTOP, topic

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


async def test_estop_answers_within_50_ms_while_the_robot_is_flooded(
    cell: Cell, processes: Processes
) -> None:
    """Another process sends 200,000-step chunks (7 MB each, refused by size before they are even copied) and
    teleop twists as fast as it can (:mod:`tests.services.robot.flood`); meanwhile ``POST /estop`` and the bus
    e-stop are timed from here."""
    estop = cell.bus.publisher(ROBOT_ESTOP)
    stamp = (await cell.latest()).header.stamp_ns
    flooder, log = processes.start("-m", "tests.services.robot.flood", cell.bus.settings.listen[0], cell.bus.cell,
                                   str(stamp), name="flood")  # fmt: skip
    times_ms: list[float] = []
    try:
        deadline = time.monotonic() + 30
        while not await _rejected_huge(cell):  # the flood is on: the robot has refused a huge chunk
            assert flooder.poll() is None and time.monotonic() < deadline, log.read_text(errors="replace")
            await asyncio.sleep(0.2)
        await asyncio.sleep(
            1.0
        )  # past the flooder's start-up (its session and declarations reaching the robot)
        async with httpx.AsyncClient(base_url=cell.url, timeout=5) as client:
            # a connection already open, as an operator console holds one (a first request also pays TCP set-up)
            assert (await client.get("/healthz")).status_code == 200
            for _ in range(20):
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
        flooder.terminate()
        await asyncio.to_thread(flooder.wait, 30)
    sent = int(log.read_text().split()[-1])
    assert sent >= 3, f"the flood sent only {sent} huge chunks"
    ordered = sorted(times_ms)
    median, p95, worst = statistics.median(ordered), ordered[18], ordered[-1]
    shown = f"median {median:.1f} ms, 95th percentile {p95:.1f} ms, worst {worst:.1f} ms"
    # 95 % within 50 ms, none past 100 ms: the flooder keeps one of this machine's two cores busy, so the last
    # few percent are the scheduler's, not the robot's (measured here: median 12 ms, worst 30-45 ms)
    assert p95 < 50 and worst < 100, f"POST /estop under the flood: {shown}"
    assert bus_ms < 100, f"the bus e-stop took {bus_ms:.0f} ms to show in the robot state"
    await asyncio.sleep(0.5)  # the last chunks in flight are decoded and counted
    ready = await cell.http("GET", "/readyz")
    assert ready.status_code == 200, ready.text
    huge_rejected = [r for k, r in ready.json()["rejections"].items() if k.endswith("/policy/actions")]
    assert (
        huge_rejected
        and huge_rejected[0]["count"] == sent
        and re.search(r"a payload of 7\d{6} bytes is over policy.actions's bound", huge_rejected[0]["last"])
    )


async def _rejected_huge(cell: Cell) -> int:
    ready = (await cell.http("GET", "/readyz")).json()
    return sum(r["count"] for k, r in ready["rejections"].items() if k.endswith("/policy/actions"))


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
