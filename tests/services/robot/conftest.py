"""The robot service as a process on real Zenoh (loopback), and the test's side of its bus."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator
from typing import Any

import httpx
import numpy as np
import pytest

from tests.conftest import Processes, listener, wait_http
from vlacell.contracts.messages import ActionChunk, RobotState, TwistCommand
from vlacell.contracts.reference import REFERENCE_ACTION_NAMES
from vlacell.contracts.topics import topic
from vlacell.core.bus import Bus, Publisher, Subscription
from vlacell.tools.buscheck import free_tcp_port


class Cell:
    def __init__(self, bus: Bus, url: str) -> None:
        self.bus = bus
        self.url = url
        self.state: Subscription[RobotState] = bus.subscribe(topic("robot.state"), depth=4)

    async def http(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        async with httpx.AsyncClient(base_url=self.url, timeout=15) as client:
            return await client.request(method, path, **kwargs)

    async def latest(self) -> RobotState:
        while self.state.get_nowait() is not None:
            pass
        return (await asyncio.wait_for(self.state.get(), 5)).message

    async def authority(self, who: str) -> None:
        """Hand the arm to ``who`` (policy or teleop) over HTTP."""
        response = await self.http("POST", "/authority", json={"authority": who})
        assert response.status_code == 200, response.text
        assert response.json()["authority"] == who

    async def stream_twist(self, linear: tuple[float, float, float], seconds: float) -> None:
        pub = self.bus.publisher(topic("robot.twist"))
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            pub.put(TwistCommand(header=pub.header(), linear_mps=linear, angular_radps=(0.0, 0.0, 0.0)))
            await asyncio.sleep(1 / 30)
        pub.close()


@contextlib.asynccontextmanager
async def robot_process(endpoint: str, cell: str, processes: Processes, *args: str) -> AsyncIterator[Cell]:
    """The robot service as a process in ``cell`` (more command-line ``args``), ready, and the test's side."""
    bus = Bus(listener(endpoint), cell=cell, service="tester")
    await bus.open()
    port = free_tcp_port()
    proc, log = processes.start(
        "-m", "vlacell.tools.cli", "robot", "--cell", cell, "--bus.connect", endpoint, "--no-bus.multicast-scouting",
        "--http-port", str(port), "--log-level", "INFO", *args, name="robot",
    )  # fmt: skip
    url = f"http://127.0.0.1:{port}"
    await asyncio.to_thread(wait_http, f"{url}/readyz", proc=proc, log=log, timeout_s=60)
    await bus.wait_for_service("robot", timeout_s=10)
    c = Cell(bus, url)
    await asyncio.wait_for(c.state.get(), 10)
    try:
        yield c
    finally:
        await bus.close()


@pytest.fixture
async def cell(endpoint: str, cell: str, processes: Processes) -> AsyncIterator[Cell]:
    async with robot_process(endpoint, cell, processes) as c:
        yield c


def chunk_now(pub: Publisher[ActionChunk], now: int, n: int = 30) -> ActionChunk:
    """``n`` steps of 0.05 m/s along y (a third of the scale), 1/30 s apart from ``now``."""
    stamps = now + np.arange(1, n + 1, dtype=np.int64) * 33_333_333
    actions = np.tile(np.array([0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0], np.float32), (n, 1))
    return ActionChunk(header=pub.header(), observation_stamp_ns=now, action_names=REFERENCE_ACTION_NAMES,
                       target_stamps_ns=stamps, actions=actions)  # fmt: skip
