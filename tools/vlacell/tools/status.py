"""``vlacell status``: is the cell up? One row per service: its ``/readyz`` answer and its liveliness tokens.

For each expected service (``camera``, ``policy``, ``robot``, ``recorder`` unless ``--services`` says
otherwise) the tool asks ``GET <url>/readyz`` and, on the bus, which instances hold a
``vlacell/<cell>/@alive/<service>/<instance>`` token. Services alive on the bus that were not expected are
listed as well (informational, not asked over HTTP). A service is OK when its ``/readyz`` answers 200 with
``ready: true`` for this cell and this service name, and, unless ``--no-check-bus``, at least one instance
(exactly one for a robot: two robots in one cell would both obey its commands) is alive on the bus.

Exit status: 0 when every expected service is OK (and the bus could be joined), 1 otherwise, 2 for bad
settings. ``--json`` (short for ``--output json``) prints the same as one JSON object.

Testing: :func:`collect` takes its collaborators (an :data:`HttpGetter` and an :data:`AliveProvider`) as
arguments; :func:`http_get` and :func:`bus_presence` are the real ones.

Threading: one asyncio loop; the HTTP requests run in worker threads, concurrently with the bus wait. Every
timeout is ``timeout_s`` (1 s by default): the tool takes about that long at most when something is missing.
"""

from __future__ import annotations

import asyncio
import json
import sys
import urllib.error
import urllib.request
from collections.abc import Awaitable, Callable, Collection, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from enum import StrEnum
from typing import Annotated, Any, Self

from pydantic import Field, field_validator, model_validator
from pydantic_settings import NoDecode, SettingsConfigDict

from vlacell.contracts.ports import HTTP_PORTS
from vlacell.core.bus import Bus, BusError
from vlacell.core.logs import configure_logging
from vlacell.core.settings import ServiceSettings, load_settings
from vlacell.tools.web import check_http_url

#: the control-plane ports the services listen on by default (their settings classes' ``http_port``)
#: the services ``vlacell status`` expects, with their default HTTP ports
DEFAULT_PORTS: dict[str, int] = {name: HTTP_PORTS[name] for name in ("camera", "policy", "robot", "recorder")}
#: services a cell may run at most one instance of
SINGLETONS: frozenset[str] = frozenset({"robot"})
#: this tool's own name in liveliness tokens
SELF = "status"


class Output(StrEnum):
    """``table``: aligned text for people; ``json``: one JSON object for tools."""

    TABLE = "table"
    JSON = "json"


class StatusSettings(ServiceSettings):
    """Settings of ``vlacell status`` (environment prefix ``VLACELL_STATUS_``; the bus and cell as usual)."""

    model_config = SettingsConfigDict(env_prefix="VLACELL_STATUS_")

    services: Annotated[tuple[str, ...], NoDecode] = Field(
        default=tuple(DEFAULT_PORTS), description="the services expected to run (comma-separated)"
    )
    camera_url: str = Field(default=f"http://127.0.0.1:{DEFAULT_PORTS['camera']}", description="camera HTTP")
    policy_url: str = Field(default=f"http://127.0.0.1:{DEFAULT_PORTS['policy']}", description="policy HTTP")
    robot_url: str = Field(default=f"http://127.0.0.1:{DEFAULT_PORTS['robot']}", description="robot HTTP")
    recorder_url: str = Field(
        default=f"http://127.0.0.1:{DEFAULT_PORTS['recorder']}", description="recorder HTTP"
    )
    timeout_s: float = Field(default=1.0, gt=0.0, le=30.0, description="HTTP timeout and bus presence wait")
    check_bus: bool = Field(default=True, description="also look for the services' liveliness tokens")
    output: Output = Field(default=Output.TABLE, description="table or json (--json is short for json)")
    log_level: str = "WARNING"

    @field_validator("services", mode="before")
    @classmethod
    def _split(cls, value: Any) -> Any:
        if isinstance(value, str):
            return tuple(part.strip() for part in value.split(",") if part.strip())
        return value

    @model_validator(mode="after")
    def _known_services(self) -> Self:
        unknown = [s for s in self.services if s not in DEFAULT_PORTS]
        if unknown:
            raise ValueError(f"no URL setting for {unknown} (known services: {', '.join(DEFAULT_PORTS)})")
        if not self.services:
            raise ValueError("expect at least one service")
        return self

    def urls(self) -> dict[str, str]:
        """Expected service -> its control-plane base URL."""
        return {s: str(getattr(self, f"{s}_url")) for s in self.services}


@dataclass(frozen=True)
class HttpResult:
    """One ``GET /readyz``: ``status`` is the HTTP status (``None``: unreachable, see ``error``)."""

    status: int | None
    body: Mapping[str, Any] = field(default_factory=dict)
    error: str = ""


#: ``(url, timeout_s) -> HttpResult``; must not raise for an unreachable or failing server
HttpGetter = Callable[[str, float], HttpResult]
#: ``(expected services) -> service -> alive instances`` in the cell; raises :class:`BusError` if the bus fails
AliveProvider = Callable[[Collection[str]], Awaitable[Mapping[str, Collection[str]]]]


def _json_object(raw: bytes) -> dict[str, Any]:
    try:
        value = json.loads(raw)
    except ValueError:
        return {}
    return value if isinstance(value, dict) else {}


def http_get(url: str, timeout_s: float) -> HttpResult:
    """GET ``url`` with a ``timeout_s`` bound (blocking; call from a worker thread). Never raises for network
    errors: an unreachable server gives ``status=None`` with the reason, an error status its JSON body.
    Raises ``ValueError`` for a URL that is not ``http://`` or ``https://``."""
    check_http_url(url)
    request = urllib.request.Request(url, headers={"accept": "application/json"})  # noqa: S310 - checked
    try:
        with urllib.request.urlopen(request, timeout=timeout_s) as response:  # noqa: S310 - checked above
            return HttpResult(int(response.status), _json_object(response.read()))
    except urllib.error.HTTPError as exc:
        with exc:
            return HttpResult(exc.code, _json_object(exc.read()))
    except urllib.error.URLError as exc:
        return HttpResult(None, error=str(exc.reason))
    except (OSError, TimeoutError) as exc:
        return HttpResult(None, error=str(exc) or type(exc).__name__)


def bus_presence(settings: StatusSettings) -> AliveProvider:
    """The real :data:`AliveProvider`: join the cell's bus as ``status``, wait until every expected service
    has a token or ``timeout_s`` passed, and return what is alive (this tool itself left out)."""

    async def alive(expected: Collection[str]) -> Mapping[str, Collection[str]]:
        bus = Bus(settings.bus, cell=settings.cell, service=SELF, instance=settings.instance)
        await bus.open()
        try:
            loop = asyncio.get_running_loop()
            deadline = loop.time() + settings.timeout_s
            while True:
                seen = bus.alive()
                seen.get(SELF, set()).discard(bus.instance)
                seen = {service: instances for service, instances in seen.items() if instances}
                if all(seen.get(s) for s in expected) or loop.time() >= deadline:
                    return seen
                await asyncio.sleep(0.05)
        finally:
            await bus.close()

    return alive


@dataclass(frozen=True)
class ServiceStatus:
    """One row. ``http``: ``ready``, ``not ready``, ``unreachable`` or ``-`` (not asked);
    ``instances``: alive on the bus (``None``: the bus was not checked or could not be joined)."""

    service: str
    expected: bool
    url: str | None
    http: str
    http_status: int | None
    reasons: tuple[str, ...]
    instances: tuple[str, ...] | None
    problems: tuple[str, ...]
    ok: bool


def evaluate(
    service: str,
    *,
    cell: str,
    url: str | None,
    result: HttpResult | None,
    instances: Collection[str] | None,
) -> ServiceStatus:
    """Judge one service from its ``/readyz`` answer (``None``: not expected, not asked) and its instances."""
    problems: list[str] = []
    reasons: tuple[str, ...] = ()
    if result is None:
        http = "-"
    elif result.status is None:
        http = "unreachable"
        problems.append(f"{url}: {result.error}")
    else:
        body = result.body
        ready = result.status == 200 and body.get("ready") is True
        http = "ready" if ready else "not ready"
        checks = body.get("checks")
        if not ready and isinstance(checks, list):
            reasons = tuple(
                f"{c.get('name', '?')}: {c.get('detail', '')}"
                for c in checks
                if isinstance(c, dict) and not c.get("ok", False)
            )
        if not ready and not reasons:
            reasons = (f"HTTP {result.status}",)
        if body.get("service") not in (None, service):
            problems.append(f"{url} answers as {body['service']!r}")
        if body.get("cell") not in (None, cell):
            problems.append(f"in cell {body['cell']!r}, not {cell!r}")
    alive = None if instances is None else tuple(sorted(instances))
    if alive is not None and result is not None:
        if not alive:
            problems.append(f"no liveliness token in cell {cell!r}")
        elif service in SINGLETONS and len(alive) > 1:
            problems.append(f"{len(alive)} instances alive: at most one {service} per cell")
    ok = result is not None and http == "ready" and not problems
    return ServiceStatus(
        service=service,
        expected=result is not None,
        url=url,
        http=http,
        http_status=None if result is None else result.status,
        reasons=reasons,
        instances=alive,
        problems=tuple(problems),
        ok=ok,
    )


@dataclass(frozen=True)
class Report:
    """The whole answer: a row per expected service (then the unexpected ones alive), the bus outcome."""

    cell: str
    rows: tuple[ServiceStatus, ...]
    bus_checked: bool
    bus_error: str

    @property
    def ok(self) -> bool:
        """Every expected service is OK and the bus (if checked) could be joined."""
        return not self.bus_error and all(r.ok for r in self.rows if r.expected)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form (``--json``)."""
        return {
            "cell": self.cell,
            "ok": self.ok,
            "bus": {"checked": self.bus_checked, "error": self.bus_error},
            "services": [asdict(r) for r in self.rows],
        }


async def collect(
    urls: Mapping[str, str],
    *,
    cell: str,
    timeout_s: float,
    get: HttpGetter,
    alive: AliveProvider | None,
) -> Report:
    """Ask every service in ``urls`` (service -> base URL) for ``/readyz`` with ``get`` (in worker threads)
    while ``alive`` (``None``: skip the bus) looks for liveliness tokens; judge each with :func:`evaluate`."""
    services = list(urls)

    async def presence() -> tuple[Mapping[str, Collection[str]] | None, str]:
        if alive is None:
            return None, ""
        try:
            return await alive(services), ""
        except BusError as exc:
            return None, str(exc)

    bus_task = asyncio.create_task(presence())
    results = await asyncio.gather(
        *(asyncio.to_thread(get, f"{urls[s].rstrip('/')}/readyz", timeout_s) for s in services)
    )
    seen, bus_error = await bus_task
    present: Mapping[str, Collection[str]] = seen or {}
    rows = [
        evaluate(s, cell=cell, url=urls[s], result=r, instances=None if seen is None else seen.get(s, ()))
        for s, r in zip(services, results, strict=True)
    ]
    rows += [
        evaluate(s, cell=cell, url=None, result=None, instances=present[s])
        for s in sorted(present)
        if s not in urls
    ]
    return Report(cell, tuple(rows), alive is not None, bus_error)


def _bus_cell(row: ServiceStatus, report: Report) -> str:
    if row.instances is None:
        return "?" if report.bus_checked else "-"
    return f"alive ({len(row.instances)})" if row.instances else "absent"


def _details(row: ServiceStatus) -> str:
    parts = list(row.problems)
    if row.instances:
        parts.append("instance " + ", ".join(i[:12] for i in row.instances))
    if not row.expected:
        parts.append("not expected (not asked over HTTP)")
    return "; ".join(parts)


def render_table(report: Report) -> str:
    """The report as an aligned text table with a summary line."""
    header = ("service", "http", "bus", "details")
    lines = [header]
    for row in report.rows:
        http = f"{row.http}: {'; '.join(row.reasons)}" if row.reasons else row.http
        lines.append((row.service, http, _bus_cell(row, report), _details(row)))
    widths = [max(len(line[i]) for line in lines) for i in range(len(header) - 1)]
    text = ["  ".join(cell.ljust(w) for cell, w in zip(line, widths, strict=False)) + "  " + line[-1]
            for line in lines]  # fmt: skip
    if report.bus_error:
        text.append(f"bus: could not join cell {report.cell!r}: {report.bus_error}")
    expected = [r for r in report.rows if r.expected]
    ready = sum(r.ok for r in expected)
    text.append(
        f"cell {report.cell!r}: {ready}/{len(expected)} services OK" + ("" if report.ok else " (FAIL)")
    )
    return "\n".join(line.rstrip() for line in text) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Print the cell's status; returns 0 when every expected service is OK, else 1 (2: bad settings)."""
    args = None if argv is None else ["--output=json" if a == "--json" else a for a in argv]
    settings = load_settings(StatusSettings, args, "vlacell status")
    configure_logging(settings.log_level, settings.log_format, service=SELF, cell=settings.cell)
    report = asyncio.run(
        collect(
            settings.urls(),
            cell=settings.cell,
            timeout_s=settings.timeout_s,
            get=http_get,
            alive=bus_presence(settings) if settings.check_bus else None,
        )
    )
    if settings.output is Output.JSON:
        sys.stdout.write(json.dumps(report.as_dict(), indent=2) + "\n")
    else:
        sys.stdout.write(render_table(report))
    return 0 if report.ok else 1
