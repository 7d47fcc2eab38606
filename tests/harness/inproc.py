"""A service in this process on the in-memory network: its runtime, its HTTP app, and a tester's bus.

The one harness for service logic tests (no Zenoh, no child process, no propagation sleeps): publications
arrive as ``put`` returns, so a test waits only for the service's own tasks to run.

    async with in_process(service, settings, make_router(service)) as cell:
        pub = cell.bus.publisher(CAMERA_FRAMES)
        ...
        response = await cell.client.get("/readyz")
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass

import httpx
from fastapi import APIRouter

from vlacell.core.bus import Bus
from vlacell.core.clock import SYSTEM_CLOCK, Clock
from vlacell.core.http import create_app
from vlacell.core.memory import MemoryNetwork
from vlacell.core.runtime import Service, ServiceRuntime, running
from vlacell.core.settings import BusSettings, ServiceSettings


@dataclass
class InProcess:
    """A running service and the test's side of its network."""

    runtime: ServiceRuntime
    bus: Bus
    client: httpx.AsyncClient
    network: MemoryNetwork

    async def until(
        self, condition: Callable[[], bool], timeout_s: float = 5.0, what: str = "condition"
    ) -> None:
        """Let the service's tasks run until ``condition()`` holds. Fails after ``timeout_s``."""
        deadline = asyncio.get_running_loop().time() + timeout_s
        while not condition():
            if asyncio.get_running_loop().time() > deadline:
                raise AssertionError(f"{what} did not hold within {timeout_s} s")
            await asyncio.sleep(0.001)


@contextlib.asynccontextmanager
async def in_process(
    service: Service,
    settings: ServiceSettings,
    *routers: APIRouter,
    network: MemoryNetwork | None = None,
    clock: Clock = SYSTEM_CLOCK,
    tester: str = "tester",
) -> AsyncIterator[InProcess]:
    """Run ``service`` (with its ``routers``) on ``network`` (a new one by default) until the block ends."""
    network = network if network is not None else MemoryNetwork()
    runtime = ServiceRuntime(service, settings, clock=clock, transport=network.transport())
    app = create_app(runtime, *routers)
    bus = Bus(BusSettings(), cell=settings.cell, service=tester, clock=clock, transport=network.transport())
    async with running(runtime):
        await bus.open()
        try:
            transport = httpx.ASGITransport(app=app)
            async with httpx.AsyncClient(transport=transport, base_url=f"http://{service.name}") as client:
                yield InProcess(runtime, bus, client, network)
        finally:
            await bus.close()
