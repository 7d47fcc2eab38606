"""``vlacell status``: the judgement and table with fake collaborators, the real HTTP getter against a local
server, and the whole command against a real robot service (the twin) in another process."""

from __future__ import annotations

import asyncio
import importlib
import json
import subprocess
import sys
import threading
import time
from collections.abc import Collection, Iterator, Mapping
from http.server import BaseHTTPRequestHandler, HTTPServer
from typing import Any

import pytest
from pydantic import BaseModel

from tests.conftest import REPO, Processes, wait_http
from vlacell.core.bus import BusError
from vlacell.tools.buscheck import free_tcp_port
from vlacell.tools.status import (
    DEFAULT_PORTS,
    AliveProvider,
    HttpResult,
    Report,
    StatusSettings,
    collect,
    evaluate,
    http_get,
    render_table,
)

URLS = {s: f"http://svc-{s}:{port}" for s, port in DEFAULT_PORTS.items()}


def ready_body(service: str, cell: str = "c1") -> dict[str, Any]:
    checks = [{"name": "bus", "ok": True, "detail": "connected"}]
    return {"ready": True, "service": service, "cell": cell, "instance": "abc", "checks": checks}


class FakeHttp:
    """Answers each URL from a table; records what was asked."""

    def __init__(self, answers: Mapping[str, HttpResult]) -> None:
        self.answers = answers
        self.asked: list[tuple[str, float]] = []

    def __call__(self, url: str, timeout_s: float) -> HttpResult:
        self.asked.append((url, timeout_s))
        return self.answers.get(url, HttpResult(None, error="connection refused"))


def fake_alive(present: Mapping[str, Collection[str]]) -> AliveProvider:
    async def alive(expected: Collection[str]) -> Mapping[str, Collection[str]]:
        return present

    return alive


def all_ready() -> dict[str, HttpResult]:
    return {f"{URLS[s]}/readyz": HttpResult(200, ready_body(s)) for s in URLS}


def run(
    answers: Mapping[str, HttpResult], alive: AliveProvider | None, urls: Mapping[str, str] = URLS
) -> Report:
    return asyncio.run(collect(urls, cell="c1", timeout_s=1.0, get=FakeHttp(answers), alive=alive))


def row(report: Report, service: str) -> Any:
    return next(r for r in report.rows if r.service == service)


def test_every_service_ready_and_alive_is_ok() -> None:
    http = FakeHttp(all_ready())
    alive = fake_alive({s: {f"{s}-1"} for s in URLS})
    report = asyncio.run(collect(URLS, cell="c1", timeout_s=0.7, get=http, alive=alive))
    assert report.ok and all(r.ok for r in report.rows)
    assert sorted(http.asked) == sorted((f"{u}/readyz", 0.7) for u in URLS.values())
    table = render_table(report)
    assert table.splitlines()[0].split() == ["service", "http", "bus", "details"]
    assert "robot     ready  alive (1)  instance robot-1" in table
    assert table.rstrip().endswith("cell 'c1': 4/4 services OK")
    json.dumps(report.as_dict())  # serialisable


def test_not_ready_lists_the_failing_checks_in_the_http_column() -> None:
    answers = all_ready()
    answers[f"{URLS['policy']}/readyz"] = HttpResult(
        503,
        {"ready": False, "service": "policy", "cell": "c1", "checks": [
            {"name": "runner", "ok": True, "detail": "loaded"},
            {"name": "input camera.frames", "ok": False, "detail": "no message received yet"},
        ]},
    )  # fmt: skip
    report = run(answers, fake_alive({s: {"i"} for s in URLS}))
    policy = row(report, "policy")
    assert not report.ok and not policy.ok and policy.http == "not ready"
    assert policy.reasons == ("input camera.frames: no message received yet",)
    assert "not ready: input camera.frames: no message received yet" in render_table(report)
    assert "FAIL" in render_table(report).splitlines()[-1]


def test_unreachable_and_absent_services_fail_with_the_reason() -> None:
    answers = {f"{URLS['robot']}/readyz": HttpResult(200, ready_body("robot"))}
    report = run(answers, fake_alive({"robot": {"r1"}}))
    assert row(report, "robot").ok
    camera = row(report, "camera")
    assert camera.http == "unreachable" and not camera.ok and camera.instances == ()
    assert camera.problems == (f"{URLS['camera']}: connection refused", "no liveliness token in cell 'c1'")
    line = next(line for line in render_table(report).splitlines() if line.startswith("camera"))
    assert "unreachable" in line and "absent" in line and "connection refused" in line


def test_a_service_that_is_ready_but_not_on_the_bus_is_not_ok() -> None:
    report = run(all_ready(), fake_alive({s: {"i"} for s in URLS if s != "recorder"}))
    assert not row(report, "recorder").ok
    assert row(report, "recorder").problems == ("no liveliness token in cell 'c1'",)


def test_two_robots_in_one_cell_are_a_problem() -> None:
    report = run(all_ready(), fake_alive({s: {"a", "b"} for s in URLS}))
    assert not row(report, "robot").ok
    assert row(report, "robot").problems == ("2 instances alive: at most one robot per cell",)
    assert row(report, "camera").ok  # several cameras services are fine


def test_wrong_cell_or_wrong_service_behind_a_url_is_a_problem() -> None:
    answers = all_ready()
    answers[f"{URLS['camera']}/readyz"] = HttpResult(200, ready_body("camera", cell="other"))
    answers[f"{URLS['policy']}/readyz"] = HttpResult(200, ready_body("robot"))
    report = run(answers, None)
    assert row(report, "camera").problems == ("in cell 'other', not 'c1'",)
    assert row(report, "policy").problems == (f"{URLS['policy']} answers as 'robot'",)
    assert not report.ok


def test_without_the_bus_only_http_counts() -> None:
    report = run(all_ready(), None)
    assert report.ok and not report.bus_checked
    assert all(r.instances is None for r in report.rows)
    assert "ready  -" in render_table(report)


def test_a_bus_that_cannot_be_joined_fails_the_report() -> None:
    async def broken(expected: Collection[str]) -> Mapping[str, Collection[str]]:
        raise BusError("cannot open Zenoh session (client): Unable to connect")

    report = run(all_ready(), broken)
    assert not report.ok and report.bus_error.startswith("cannot open")
    assert all(r.ok for r in report.rows)  # every service itself looked fine
    table = render_table(report)
    assert "bus: could not join cell 'c1': cannot open" in table and "robot     ready  ?\n" in table


def test_unexpected_services_on_the_bus_are_listed_not_judged() -> None:
    urls = {"robot": URLS["robot"]}
    report = run(all_ready(), fake_alive({"robot": {"r"}, "router": {"z"}, "tester": {"t"}}), urls)
    assert [r.service for r in report.rows] == ["robot", "router", "tester"]
    assert report.ok
    router = row(report, "router")
    assert router.http == "-" and not router.expected and router.instances == ("z",)
    assert "not expected" in render_table(report)


def test_a_non_json_error_body_still_gives_a_reason() -> None:
    result = evaluate("robot", cell="c1", url="http://x", result=HttpResult(500, {}), instances=("i",))
    assert result.http == "not ready" and result.reasons == ("HTTP 500",)


# -- settings -------------------------------------------------------------------------------------------------


def test_settings_parse_services_and_urls(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("VLACELL_STATUS_SERVICES", "robot, camera")
    settings = StatusSettings(robot_url="http://10.0.0.5:8003")
    assert settings.urls() == {"robot": "http://10.0.0.5:8003", "camera": "http://127.0.0.1:8001"}
    assert settings.timeout_s == 1.0


def test_unknown_service_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    from vlacell.tools.status import main

    with pytest.raises(SystemExit) as exc:
        main(["--services", "robot,gripper"])
    assert exc.value.code == 2
    assert "gripper" in capsys.readouterr().err


@pytest.mark.parametrize("service", list(DEFAULT_PORTS))
def test_default_urls_are_the_services_default_ports(service: str) -> None:
    try:
        module = importlib.import_module(f"vlacell.{service}.settings")
    except ModuleNotFoundError:
        pytest.fail(f"vlacell.{service}.settings does not exist yet")
    classes = [
        c for c in vars(module).values()
        if isinstance(c, type) and issubclass(c, BaseModel) and c.__module__ == module.__name__
        and "http_port" in c.model_fields
    ]  # fmt: skip
    assert classes, module
    assert classes[0].model_fields["http_port"].default == DEFAULT_PORTS[service]


# -- the real HTTP getter -------------------------------------------------------------------------------------


class _Handler(BaseHTTPRequestHandler):
    def do_GET(self) -> None:
        if self.path == "/slow/readyz":
            time.sleep(1.0)
        code, body = {
            "/ok/readyz": (200, json.dumps(ready_body("robot")).encode()),
            "/busy/readyz": (503, json.dumps({"ready": False, "checks": []}).encode()),
            "/html/readyz": (502, b"<html>bad gateway</html>"),
        }.get(self.path, (404, b"{}"))
        self.send_response(code)
        self.send_header("content-type", "application/json")
        self.send_header("content-length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, format: str, *args: Any) -> None:
        pass


@pytest.fixture
def server() -> Iterator[str]:
    httpd = HTTPServer(("127.0.0.1", 0), _Handler)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{httpd.server_address[1]}"
    httpd.shutdown()
    httpd.server_close()


def test_http_get_reads_json_bodies_of_any_status(server: str) -> None:
    ok = http_get(f"{server}/ok/readyz", 1.0)
    assert ok.status == 200 and ok.body["service"] == "robot" and not ok.error
    busy = http_get(f"{server}/busy/readyz", 1.0)
    assert busy.status == 503 and busy.body["ready"] is False
    html = http_get(f"{server}/html/readyz", 1.0)
    assert html.status == 502 and html.body == {}


def test_http_get_never_raises_for_an_unreachable_or_slow_server(server: str) -> None:
    refused = http_get(f"http://127.0.0.1:{free_tcp_port()}/readyz", 1.0)
    assert refused.status is None and "refused" in refused.error.lower()
    start = time.monotonic()
    slow = http_get(f"{server}/slow/readyz", 0.2)
    assert slow.status is None and "timed out" in slow.error and time.monotonic() - start < 0.9


# -- the whole command against a real robot service -------------------------------------------------------------


@pytest.mark.integration
@pytest.mark.timeout(90)
async def test_status_shows_the_robot_ready_and_alive_and_the_rest_unreachable(
    endpoint: str, cell: str, processes: Processes
) -> None:
    port = free_tcp_port()
    proc, log = processes.start(
        "-m", "vlacell.tools.cli", "robot", "--cell", cell, "--bus.listen", endpoint, "--no-bus.multicast-scouting",
        "--http-port", str(port), "--no-publish-cameras", "--log-level", "WARNING", name="robot",
    )  # fmt: skip
    await asyncio.to_thread(wait_http, f"http://127.0.0.1:{port}/readyz", proc=proc, log=log, timeout_s=60)
    argv = [
        sys.executable, "-m", "vlacell.tools.cli", "status", "--cell", cell,
        "--bus.connect", endpoint, "--no-bus.multicast-scouting", "--timeout-s", "2",
        "--robot-url", f"http://127.0.0.1:{port}",
        *(a for s in ("camera", "policy", "recorder") for a in (f"--{s}-url", f"http://127.0.0.1:{free_tcp_port()}")),
    ]  # fmt: skip
    out = await asyncio.to_thread(subprocess.run, [*argv, "--json"], capture_output=True, text=True, cwd=REPO,
                                  timeout=30)  # fmt: skip
    assert out.returncode == 1, out.stdout + out.stderr
    report = json.loads(out.stdout)
    rows = {r["service"]: r for r in report["services"]}
    assert report["cell"] == cell and not report["ok"] and report["bus"] == {"checked": True, "error": ""}
    robot = rows["robot"]
    assert robot["ok"] and robot["http"] == "ready" and len(robot["instances"]) == 1, robot
    for service in ("camera", "policy", "recorder"):
        assert rows[service]["http"] == "unreachable" and rows[service]["instances"] == [], rows[service]
    assert "status" not in rows  # the tool does not list itself
    table = await asyncio.to_thread(
        subprocess.run, argv, capture_output=True, text=True, cwd=REPO, timeout=30
    )
    assert table.returncode == 1
    lines = {line.split()[0]: line for line in table.stdout.splitlines() if line}
    assert "ready" in lines["robot"] and "alive (1)" in lines["robot"]
    assert "unreachable" in lines["camera"] and "absent" in lines["camera"]
    assert "1/4 services OK (FAIL)" in table.stdout
