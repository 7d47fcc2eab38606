"""The FastAPI control plane of a service: app factory, lifespan, ``/healthz``, ``/readyz``, ``/metrics``.

Thin by design: endpoints read the runtime's state; all logic lives in the service. The lifespan starts the
runtime (bus + service) when uvicorn starts and stops it on shutdown.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI
from fastapi.responses import JSONResponse, PlainTextResponse

from shared import __version__
from shared.metrics import CONTENT_TYPE, Metric, render
from shared.runtime import ServiceRuntime, running


def _bus_metrics(runtime: ServiceRuntime) -> list[Metric]:
    messages = Metric("vlacell_bus_messages_total", "counter", "messages per key expression and direction")
    octets = Metric("vlacell_bus_bytes_total", "counter", "payload bytes per key expression and direction")
    dropped = Metric("vlacell_bus_dropped_total", "counter", "messages dropped by a full subscriber queue")
    rejected = Metric(
        "vlacell_bus_rejected_total", "counter", "malformed or foreign-schema messages rejected"
    )
    age = Metric("vlacell_bus_input_age_seconds", "gauge", "seconds since the last accepted message")
    now = runtime.clock.monotonic_ns()
    for c in runtime.bus.counters():
        labels = {"topic": c["topic"], "key": c["key"]}
        messages.add(c["sent"], direction="sent", **labels)
        messages.add(c["received"], direction="received", **labels)
        octets.add(c["bytes_sent"], direction="sent", **labels)
        octets.add(c["bytes_received"], direction="received", **labels)
        dropped.add(c["dropped"], **labels)
        rejected.add(c["rejected"], **labels)
        if c["last_received_monotonic_ns"] is not None:
            age.add((now - c["last_received_monotonic_ns"]) / 1e9, **labels)
    ready, _ = runtime.readiness()
    up = Metric("vlacell_service_ready", "gauge", "1 when /readyz would answer 200")
    up.add(1 if ready else 0)
    uptime = Metric("vlacell_service_uptime_seconds", "gauge", "seconds since the runtime was created")
    uptime.add(runtime.uptime_s())
    peers = Metric("vlacell_bus_services_alive", "gauge", "instances alive per service in this cell")
    for service, instances in sorted(runtime.bus.alive().items()):
        peers.add(len(instances), peer=service)
    return [messages, octets, dropped, rejected, age, up, uptime, peers]


def create_app(runtime: ServiceRuntime) -> FastAPI:
    """Build the service's FastAPI app; its lifespan starts and stops ``runtime``."""

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        async with running(runtime):
            yield

    name = runtime.service.name
    app = FastAPI(title=f"vlacell {name}", version=__version__, lifespan=lifespan)

    @app.get("/healthz", tags=["health"])
    async def healthz() -> dict[str, Any]:
        """Liveness: the process and its event loop answer."""
        return {
            "status": "alive",
            "service": name,
            "state": runtime.state.value,
            "uptime_s": runtime.uptime_s(),
        }

    @app.get("/readyz", tags=["health"])
    async def readyz() -> JSONResponse:
        """Readiness: bus connected and every service check (fresh inputs, ...) holds. 503 with reasons if not."""
        ready, checks = runtime.readiness()
        body = {
            "ready": ready,
            "service": name,
            "cell": runtime.settings.cell,
            "instance": runtime.bus.instance,
            "checks": [{"name": c.name, "ok": c.ok, "detail": c.detail} for c in checks],
            # informational: rejected input does not make a service unready, but the reason must be visible
            "rejections": {
                c["key"]: {"count": c["rejected"], "last": c["last_rejection"]}
                for c in runtime.bus.counters()
                if c["rejected"]
            },
        }
        return JSONResponse(body, status_code=200 if ready else 503)

    @app.get("/metrics", tags=["health"], response_class=PlainTextResponse)
    async def metrics() -> PlainTextResponse:
        """Prometheus text format: bus counters per topic, readiness, uptime, and the service's own."""
        families = _bus_metrics(runtime) + runtime.service.metrics()
        text = render(families, service=name, cell=runtime.settings.cell)
        return PlainTextResponse(text, media_type=CONTENT_TYPE)

    router = runtime.service.router()
    if router is not None:
        app.include_router(router)
    return app
