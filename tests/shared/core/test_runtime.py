"""The service runtime: HTTP control plane in-process, and signals / shutdown across processes."""

from __future__ import annotations

import asyncio
import signal
import time
from collections.abc import AsyncIterator
from typing import Any

import httpx
import numpy as np
import pytest
from fastapi import APIRouter

from tests.conftest import Processes, connector, listener, wait_http
from vlacell.contracts.messages import Ping
from vlacell.contracts.topics import topic
from vlacell.core.bus import Bus, Subscription
from vlacell.core.clock import ManualClock
from vlacell.core.http import create_app
from vlacell.core.runtime import Check, Service, ServiceRuntime, State, freshness, running
from vlacell.core.settings import ServiceSettings
from vlacell.tools.buscheck import free_tcp_port


class PingWatcher(Service):
    """A service that needs fresh pings (bound 200 ms) to be ready, and can crash a task on request."""

    name = "watcher"

    def __init__(self, crash: bool = False) -> None:
        self.crash = crash
        self.pings: Subscription[Ping] | None = None
        self.stopped = False

    async def start(self, runtime: ServiceRuntime) -> None:
        self.pings = runtime.bus.subscribe(topic("diag.ping"))
        if self.crash:
            runtime.spawn(self._boom(), "boom")

    async def _boom(self) -> None:
        raise RuntimeError("camera unplugged")

    async def stop(self) -> None:
        self.stopped = True

    def checks(self, now_monotonic_ns: int) -> list[Check]:
        assert self.pings is not None
        return [freshness(self.pings, 200, now_monotonic_ns)]


def hello_router() -> APIRouter:
    router = APIRouter()

    @router.get("/hello")
    async def hello() -> dict[str, str]:
        return {"hello": "world"}

    return router


def settings_for(endpoint: str, cell: str) -> ServiceSettings:
    return ServiceSettings(cell=cell, bus=listener(endpoint), http_port=0)


@pytest.fixture
async def client_and_runtime(endpoint: str, cell: str) -> AsyncIterator[tuple[httpx.AsyncClient, Any, Any]]:
    clock = ManualClock(start_ns=10**9)
    service = PingWatcher()
    runtime = ServiceRuntime(service, settings_for(endpoint, cell), clock=clock)
    app = create_app(runtime, hello_router())
    async with running(runtime):
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://svc") as client:
            yield client, runtime, clock
    assert service.stopped and runtime.state is State.STOPPED and not runtime.bus.is_open


async def _ping(bus: Bus) -> None:
    pub = bus.publisher(topic("diag.ping"))
    pub.put(Ping(header=pub.header(), sent_monotonic_ns=0, payload=np.zeros(8, np.uint8), checksum=0))


async def test_healthz_answers_alive(client_and_runtime: Any) -> None:
    client, _, _ = client_and_runtime
    response = await client.get("/healthz")
    assert response.status_code == 200
    assert response.json()["status"] == "alive" and response.json()["service"] == "watcher"


async def test_readyz_follows_input_freshness_on_a_fake_clock(client_and_runtime: Any) -> None:
    client, runtime, clock = client_and_runtime
    response = await client.get("/readyz")
    assert response.status_code == 503
    detail = {c["name"]: c for c in response.json()["checks"]}
    assert detail["input diag.ping"]["detail"] == "no message received yet"
    assert detail["bus"]["ok"]

    await _ping(runtime.bus)  # local publication: delivered to our own subscription
    for _ in range(100):
        if runtime.service.pings.counters.received:
            break
        await asyncio.sleep(0.01)
    clock.advance(150_000_000)
    response = await client.get("/readyz")
    assert response.status_code == 200, response.json()

    clock.advance(100_000_000)  # now 250 ms since the ping: stale
    response = await client.get("/readyz")
    assert response.status_code == 503
    stale = {c["name"]: c for c in response.json()["checks"]}["input diag.ping"]
    assert not stale["ok"] and stale["detail"].startswith("stale: last message 250 ms ago")


async def test_metrics_are_prometheus_text(client_and_runtime: Any) -> None:
    client, runtime, _ = client_and_runtime
    await _ping(runtime.bus)
    await asyncio.sleep(0.2)
    response = await client.get("/metrics")
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/plain; version=0.0.4")
    text = response.text
    assert "# TYPE vlacell_bus_messages_total counter" in text
    assert 'direction="sent"' in text and 'topic="diag.ping"' in text
    assert 'service="watcher"' in text
    assert "vlacell_service_ready{" in text
    for line in text.splitlines():
        assert line.startswith("#") or line.rsplit(" ", 1)[1].replace(".", "", 1).lstrip("-").isdigit(), line


async def test_service_routes_are_mounted(client_and_runtime: Any) -> None:
    client, _, _ = client_and_runtime
    assert (await client.get("/hello")).json() == {"hello": "world"}


async def test_a_crashed_task_makes_the_service_unready_with_the_reason(endpoint: str, cell: str) -> None:
    runtime = ServiceRuntime(PingWatcher(crash=True), settings_for(endpoint, cell))
    async with running(runtime):
        await asyncio.sleep(0.05)
        ready, checks = runtime.readiness()
    assert not ready
    assert any("task boom crashed: RuntimeError: camera unplugged" in c.detail for c in checks)


async def test_start_failure_closes_the_bus_and_reraises(endpoint: str, cell: str) -> None:
    class Broken(Service):
        name = "broken"

        async def start(self, runtime: ServiceRuntime) -> None:
            raise ValueError("impossible config")

    runtime = ServiceRuntime(Broken(), settings_for(endpoint, cell))
    with pytest.raises(ValueError, match="impossible config"):
        await runtime.start()
    assert runtime.state is State.FAILED and not runtime.bus.is_open


@pytest.mark.integration
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
async def test_signal_stops_a_service_within_2s_with_its_session_closed(
    sig: signal.Signals, endpoint: str, cell: str, processes: Processes
) -> None:
    observer = Bus(listener(endpoint), cell=cell, service="observer")
    await observer.open()
    try:
        port = free_tcp_port()
        proc, log = processes.start(
            "-m", "vlacell.tools.cli", "echo", "--cell", cell, "--bus.connect", endpoint, "--no-bus.multicast-scouting",
            "--http-port", str(port), name="echo",
        )  # fmt: skip
        base = f"http://127.0.0.1:{port}"
        await asyncio.to_thread(wait_http, f"{base}/readyz", proc=proc, log=log)
        for path in ("/healthz", "/metrics"):
            assert (await asyncio.to_thread(httpx.get, base + path)).status_code == 200
        await observer.wait_for_service("echo", timeout_s=10)

        start = time.monotonic()
        proc.send_signal(sig)
        code = await asyncio.to_thread(proc.wait, 5)
        elapsed = time.monotonic() - start
        # A gracefully closed session withdraws its liveliness token at once (a killed one only after the
        # lease expires, ~10 s): seeing it vanish quickly proves the session was closed.
        await observer.wait_for_service("echo", present=False, timeout_s=1)
    finally:
        await observer.close()
    output = log.read_text()
    assert code == 0, output
    assert elapsed < 2.0, f"stopping took {elapsed:.2f} s"
    assert "bus closed" in output and "service stopped" in output


@pytest.mark.integration
def test_a_service_that_cannot_open_its_bus_exits_1(endpoint: str, cell: str, processes: Processes) -> None:
    proc, log = processes.start(
        "-m", "vlacell.tools.cli", "echo", "--cell", cell, "--bus.mode", "client", "--no-bus.multicast-scouting",
        "--bus.connect", "tcp/127.0.0.1:1", "--http-port", "0", name="echo",
    )  # fmt: skip
    code = proc.wait(30)
    assert code == 1, log.read_text()
    assert "cannot open Zenoh session" in log.read_text()


def test_connected_needs_a_peer_when_endpoints_are_configured(endpoint: str) -> None:
    bus = Bus(connector(endpoint), cell="x", service="y")
    assert not bus.connected  # not open
