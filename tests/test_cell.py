"""The cell so far, end to end: router + robot (twin) + camera (twin device streams) + policy (scripted expert),
each its own process on a routed Zenoh network; one episode started on the bus ends with the cube in the box."""

from __future__ import annotations

import asyncio
import signal
import time
from collections.abc import AsyncIterator

import pytest

from shared.bus import Bus
from shared.messages import EpisodeEvent, EpisodeEventKind
from shared.settings import BusSettings, ZenohMode
from shared.tools.buscheck import free_tcp_port
from shared.topics import topic
from tests.conftest import Processes, wait_http

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(240)]

TASK = "Pick up the green cube and put it in the blue box."


@pytest.fixture
async def cell_bus(endpoint: str, cell: str, processes: Processes) -> AsyncIterator[Bus]:
    client = [
        "--cell",
        cell,
        "--bus.mode",
        "client",
        "--bus.connect",
        endpoint,
        "--no-bus.multicast-scouting",
    ]
    router_port = free_tcp_port()
    router, log = processes.start("-m", "shared.cli", "router", "--cell", cell, "--bus.listen", endpoint,
                                  "--http-port", str(router_port), name="router")  # fmt: skip
    await asyncio.to_thread(wait_http, f"http://127.0.0.1:{router_port}/readyz", proc=router, log=log)
    ports = {name: free_tcp_port() for name in ("robot", "camera", "policy")}
    # The scripted expert plans for 0.15 m/s per unit of normalised action; the robot must scale alike.
    processes.start("-m", "shared.cli", "robot", *client, "--http-port", str(ports["robot"]),
                    "--action-mapping.linear-scale-mps", "0.15", name="robot")  # fmt: skip
    processes.start("-m", "shared.cli", "camera", *client, "--http-port", str(ports["camera"]),
                    "--config-file", "services/camera/examples/twin.yaml", name="camera")  # fmt: skip
    processes.start("-m", "shared.cli", "policy", *client, "--http-port", str(ports["policy"]), name="policy")
    bus = Bus(BusSettings(mode=ZenohMode.CLIENT, connect=(endpoint,), multicast_scouting=False), cell=cell,
              service="tester")  # fmt: skip
    await bus.open()
    try:
        for name, port in ports.items():
            await asyncio.to_thread(wait_http, f"http://127.0.0.1:{port}/healthz", timeout_s=90)
            await bus.wait_for_service(name, timeout_s=30)
        assert router.poll() is None, log.read_text()
        yield bus
    finally:
        await bus.close()


async def test_one_episode_puts_the_cube_in_the_box(cell_bus: Bus, processes: Processes) -> None:
    status_sub = cell_bus.subscribe(topic("sim.task"))
    chunks = cell_bus.subscribe(topic("policy.actions"), depth=512)
    frames = cell_bus.subscribe(topic("camera.frames"))
    deadline = time.monotonic() + 30
    while not (fs := (await asyncio.wait_for(frames.get(), 10)).message).complete:
        assert time.monotonic() < deadline, f"no complete frame set yet: {fs.missing}"
    assert {f.camera for f in fs.frames} == {"top", "side", "wrist"}
    await asyncio.sleep(1.0)  # every service has seen the others' subscriptions
    events = cell_bus.publisher(topic("episode.events"))
    events.put(
        EpisodeEvent(header=events.header(), episode_id="ep-1", kind=EpisodeEventKind.STARTED, task=TASK)
    )
    grasped, n_chunks, start = False, 0, time.monotonic()
    while time.monotonic() - start < 90:
        status = (await asyncio.wait_for(status_sub.get(), 10)).message
        while chunks.get_nowait() is not None:
            n_chunks += 1
        grasped |= status.grasped.get("green", False)
        if status.in_box.get("green"):
            break
    else:
        pytest.fail(f"the cube never reached the box (grasped: {grasped}, chunks: {n_chunks})")
    assert grasped and n_chunks > 5
    events.put(EpisodeEvent(header=events.header(), episode_id="ep-1", kind=EpisodeEventKind.STOPPED))


async def test_sigint_stops_every_process_cleanly(cell_bus: Bus, processes: Processes) -> None:
    children = processes.started
    for proc in reversed(children):
        proc.send_signal(signal.SIGINT)
    codes = [await asyncio.to_thread(proc.wait, 5) for proc in children]
    assert codes == [0] * len(children)
