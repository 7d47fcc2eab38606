"""The FastAPI control plane of a service and the process entry point.

:func:`create_app` builds the app: ``/healthz``, ``/readyz``, ``/metrics`` and the service's own routers. Thin by
design: endpoints read the runtime's state; all logic lives in the service. The lifespan starts the runtime
(bus + service) when uvicorn starts and stops it on shutdown. :func:`run_service` is the process entry point:
uvicorn serves the app on the same asyncio loop as the bus; SIGTERM/SIGINT stop it gracefully (bus closed,
liveliness token withdrawn) within ``shutdown_timeout_ms``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

import uvicorn
from fastapi import APIRouter, FastAPI
from fastapi.responses import JSONResponse, PlainTextResponse

from vlacell.core import __version__
from vlacell.core.auth import BearerAuth, check_exposure
from vlacell.core.cellclock import CellClock
from vlacell.core.clock import SYSTEM_CLOCK, Clock
from vlacell.core.lifecycle import die_with_parent, normal_scheduling
from vlacell.core.logs import configure_logging
from vlacell.core.metrics import CONTENT_TYPE, Metric, render
from vlacell.core.runtime import Service, ServiceRuntime, StartupError, State, running
from vlacell.core.settings import ClockSource, ServiceSettings

log = logging.getLogger(__name__)


def _bus_metrics(runtime: ServiceRuntime) -> list[Metric]:
    messages = Metric("vlacell_bus_messages_total", "counter", "messages per key expression and direction")
    octets = Metric("vlacell_bus_bytes_total", "counter", "payload bytes per key expression and direction")
    dropped = Metric(
        "vlacell_bus_dropped_total",
        "counter",
        "messages lost: a lossless queue stayed full, or delivery failed",
    )
    superseded = Metric(
        "vlacell_bus_superseded_total",
        "counter",
        "latest-wins messages replaced by a newer one before they were consumed (by design, not a loss)",
    )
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
        superseded.add(c["superseded"], **labels)
        rejected.add(c["rejected"], **labels)
        if c["last_received_monotonic_ns"] is not None:
            age.add((now - c["last_received_monotonic_ns"]) / 1e9, **labels)
    ready, _ = runtime.readiness()
    up = Metric("vlacell_service_ready", "gauge", "1 when /readyz would answer 200")
    up.add(1 if ready else 0)
    uptime = Metric("vlacell_service_uptime_seconds", "gauge", "seconds since the runtime was created")
    uptime.add(runtime.uptime_s())
    handler_errors = Metric(
        "vlacell_service_handler_errors_total",
        "counter",
        "messages a consume task's handler failed on (skipped)",
    )
    for task, count in sorted(runtime.handler_errors.items()):
        handler_errors.add(count, task=task)
    peers = Metric("vlacell_bus_services_alive", "gauge", "instances alive per service in this cell")
    for service, instances in sorted(runtime.bus.alive().items()):
        peers.add(len(instances), peer=service)
    return [messages, octets, dropped, superseded, rejected, age, up, uptime, peers, handler_errors]


def create_app(runtime: ServiceRuntime, *routers: APIRouter) -> FastAPI:
    """Build the service's FastAPI app with its own ``routers``; its lifespan starts and stops ``runtime``.

    With a bearer token configured (:mod:`vlacell.core.auth`), every mutating route, the service's protected
    reads and WebSockets need it; ``POST /estop`` never does. Raises ``ValueError`` (a
    :class:`~vlacell.core.auth.TokenError` included) for an unreadable token, or a control plane that would
    listen beyond loopback without one."""
    token = runtime.settings.token()
    check_exposure(runtime.settings.http_host, token)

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

    for router in routers:
        app.include_router(router)
    app.add_middleware(BearerAuth, token=token, protected_reads=runtime.service.protected_reads)
    return app


class _Server(uvicorn.Server):
    """uvicorn without its own signal handling (the runtime installs handlers on the loop) and with the
    bound address reported back (``http_port=0`` picks a free port)."""

    def __init__(self, config: uvicorn.Config, runtime: ServiceRuntime) -> None:
        super().__init__(config)
        self._runtime = runtime

    @contextlib.contextmanager
    def capture_signals(self) -> Any:
        yield

    async def startup(self, sockets: Any = None) -> None:
        await super().startup(sockets)
        for server in self.servers:
            for sock in server.sockets:
                host, port = sock.getsockname()[:2]
                self._runtime.http_address = (host, port)
                log.info("http listening", extra={"http_host": host, "http_port": port})
                return


async def serve(runtime: ServiceRuntime, app: FastAPI) -> int:
    """Start ``runtime``, then serve ``app`` until SIGTERM/SIGINT (its lifespan stops the runtime). Returns the
    exit status: 1 when the start failed (a :class:`~vlacell.core.runtime.StartupError` is one log line)."""
    settings = runtime.settings
    config = uvicorn.Config(
        app,
        host=settings.http_host,
        port=settings.http_port,
        log_config=None,
        access_log=False,
        lifespan="on",
        timeout_graceful_shutdown=max(1, settings.shutdown_timeout_ms // 2000),
    )
    server = _Server(config, runtime)
    loop = asyncio.get_running_loop()

    def _on_signal(sig: signal.Signals) -> None:
        log.info("signal received, stopping", extra={"signal": sig.name})
        if server.should_exit:
            server.force_exit = True
        server.should_exit = True

    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, _on_signal, sig)
    try:
        # Started before uvicorn, so a start-up failure is the runtime's log line (one line for a
        # StartupError), not an ASGI lifespan traceback.
        try:
            await runtime.start()
        except StartupError:
            return 1
        except Exception:  # noqa: BLE001  # runtime.start logged it with its traceback
            return 1
        if server.should_exit:  # stopped while starting (a long model load)
            await runtime.stop()
            return 0
        await server.serve()
    except SystemExit:  # uvicorn exits this way when it cannot start (e.g. the port is taken)
        log.error("start-up failed, exiting")
        return 1
    finally:
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.remove_signal_handler(sig)
        if runtime.state is State.RUNNING:  # uvicorn gave up before its lifespan could stop the runtime
            await runtime.stop()
    if runtime.state is State.FAILED or (runtime.state is not State.STOPPED and not server.started):
        return 1
    return 0


def clock_for(settings: ServiceSettings) -> Clock:
    """The clock ``settings.clock`` names: the host's, or a :class:`CellClock` that follows the bus (required:
    not ready without ticks; or auto: the host's time until the first tick, and on a cell without a twin)."""
    if settings.clock is ClockSource.SYSTEM:
        return SYSTEM_CLOCK
    return CellClock(required=settings.clock is ClockSource.CELL)


def run_service(
    service: Service, settings: ServiceSettings, *routers: APIRouter, clock: Clock | None = None
) -> int:
    """Process entry point: configure logging, build the runtime (on ``clock``, by default the one the settings
    name) and the app (with the service's own ``routers``), serve until SIGTERM/SIGINT. Returns the exit
    status."""
    configure_logging(settings.log_level, settings.log_format, service=service.name, cell=settings.cell)
    die_with_parent()
    normal_scheduling()
    runtime = ServiceRuntime(service, settings, clock=clock if clock is not None else clock_for(settings))
    try:
        app = create_app(runtime, *routers)
    except ValueError as exc:  # no token where one is needed, an unreadable token file
        log.error(f"cannot start: {exc}")
        return 1
    return asyncio.run(serve(runtime, app))
