"""Bearer tokens on the control planes: which requests need one, constant-time checks, the middleware's 401s
(and 4401 for a WebSocket), every service's mutating routes covered, the e-stop open to all, and a service that
would listen beyond loopback without a token refusing to start."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import httpx
import pytest
from fastapi import FastAPI

from tests.conftest import REPO, Processes, wait_http
from vlacell.core.auth import (
    OPEN_PATHS,
    BearerAuth,
    TokenError,
    check_exposure,
    is_loopback_host,
    needs_token,
    presented_token,
    read_token,
)
from vlacell.tools.buscheck import free_tcp_port

TOKEN = "k7R2-test-token-0123456789"


def test_the_token_file_wins_and_bad_tokens_are_refused(tmp_path: Path) -> None:
    good = tmp_path / "token"
    good.write_text(TOKEN + "\n# a comment line\n")
    assert read_token("ignored-because-the-file-wins", good) == TOKEN
    assert read_token(TOKEN, None) == TOKEN
    assert read_token(None, None) is None
    empty = tmp_path / "empty"
    empty.write_text("\n")
    for token, path, message in [(None, empty, "is empty"), (None, tmp_path / "nope", "cannot read"),
                                 ("short", None, "shorter than 16")]:  # fmt: skip
        with pytest.raises(TokenError, match=message):
            read_token(token, path)


@pytest.mark.parametrize(
    ("host", "loopback"),
    [("127.0.0.1", True), ("127.0.0.2", True), ("::1", True), ("[::1]", True), ("localhost", True),
     ("0.0.0.0", False), ("::", False), ("10.0.0.5", False), ("cell.local", False)],
)  # fmt: skip
def test_loopback_binds_are_told_apart(host: str, loopback: bool) -> None:
    assert is_loopback_host(host) is loopback
    if loopback:
        check_exposure(host, None)
    else:
        with pytest.raises(ValueError, match="without a token"):
            check_exposure(host, None)
        check_exposure(host, TOKEN)  # with a token it may listen anywhere


@pytest.mark.parametrize(
    ("method", "path", "needed"),
    [("POST", "/episodes", True), ("POST", "/estop", False), ("POST", "/api/estop", False),
     ("POST", "/estop/reset", True), ("DELETE", "/episodes/ep-1", True), ("PUT", "/x", True),
     ("GET", "/state", False), ("HEAD", "/state", False), ("GET", "/episodes/ep-1/mcap", True),
     ("WEBSOCKET", "/ws/teleop", True)],
)  # fmt: skip
def test_what_needs_the_token(method: str, path: str, needed: bool) -> None:
    assert needs_token(method, path, [re.compile(r"/episodes/[^/]+/mcap")]) is needed


def test_the_token_is_read_from_the_header_or_the_query() -> None:
    assert presented_token([(b"authorization", f"Bearer {TOKEN}".encode())], b"") == TOKEN
    assert presented_token([(b"Authorization", f"bearer  {TOKEN}".encode())], b"") == TOKEN
    assert presented_token([(b"authorization", b"Basic dXNlcjpwYXNz")], b"") is None
    assert presented_token([], f"token={TOKEN}&x=1".encode()) == TOKEN
    assert presented_token([], b"") is None


def _app(token: str | None) -> FastAPI:
    app = FastAPI()

    @app.post("/episodes")
    async def start() -> dict[str, str]:
        return {"ok": "started"}

    @app.post("/estop")
    async def estop() -> dict[str, str]:
        return {"estop": "latched"}

    @app.get("/state")
    async def state() -> dict[str, str]:
        return {"state": "fine"}

    @app.get("/episodes/{episode_id}/mcap")
    async def download(episode_id: str) -> dict[str, str]:
        return {"file": episode_id}

    app.add_middleware(BearerAuth, token=token, protected_reads=[r"/episodes/[^/]+/mcap"])
    return app


async def test_the_middleware_answers_401_without_the_right_token_and_lets_the_estop_through() -> None:
    transport = httpx.ASGITransport(app=_app(TOKEN))
    async with httpx.AsyncClient(transport=transport, base_url="http://svc") as client:
        right = {"authorization": f"Bearer {TOKEN}"}
        for headers in ({}, {"authorization": "Bearer wrong-token-0123456789"}):
            refused = await client.post("/episodes", headers=headers)
            assert refused.status_code == 401 and refused.headers["www-authenticate"] == "Bearer"
            assert "bearer token is required" in refused.json()["detail"]
            assert (await client.get("/episodes/ep-1/mcap", headers=headers)).status_code == 401
        assert (await client.post("/episodes", headers=right)).status_code == 200, "positive control"
        assert (await client.get("/episodes/ep-1/mcap", params={"token": TOKEN})).status_code == 200
        assert (await client.post("/estop")).status_code == 200, "stopping is everyone's right"
        assert (await client.get("/state")).status_code == 200
    open_app = httpx.ASGITransport(app=_app(None))
    async with httpx.AsyncClient(transport=open_app, base_url="http://svc") as client:
        assert (await client.post("/episodes")).status_code == 200, "no token configured: nothing is checked"


async def test_a_websocket_without_the_token_is_closed_with_4401() -> None:
    reached: list[str] = []

    async def app(scope: Any, receive: Any, send: Any) -> None:
        reached.append(scope["path"])

    sent: list[dict[str, Any]] = []

    async def receive() -> dict[str, Any]:
        return {"type": "websocket.connect"}

    async def send(message: Any) -> None:
        sent.append(message)

    auth = BearerAuth(app, TOKEN)
    scope = {"type": "websocket", "path": "/ws/teleop", "headers": [], "query_string": b""}
    await auth(scope, receive, send)
    assert sent == [{"type": "websocket.close", "code": 4401, "reason": "a bearer token is required"}]
    assert reached == [] and auth.refused == 1
    await auth({**scope, "query_string": f"token={TOKEN}".encode()}, receive, send)
    assert reached == ["/ws/teleop"], "positive control: with the token it reaches the app"


def _routes() -> list[tuple[str, str, str, tuple[str, ...]]]:
    """(service, method, path, protected reads) of every route every service's router declares."""
    import vlacell.camera.api
    import vlacell.console.api
    import vlacell.policy.api
    import vlacell.recorder.api
    import vlacell.robot.api
    from vlacell.console.service import ConsoleService
    from vlacell.recorder.service import RecorderService

    modules: dict[str, tuple[Any, tuple[str, ...]]] = {
        "camera": (vlacell.camera.api, ()), "policy": (vlacell.policy.api, ()), "robot": (vlacell.robot.api, ()),
        "recorder": (vlacell.recorder.api, RecorderService.protected_reads),
        "console": (vlacell.console.api, ConsoleService.protected_reads),
    }  # fmt: skip
    rows = []
    for name, (module, protected) in modules.items():
        router = module.make_router(SimpleNamespace(settings=SimpleNamespace()))
        for route in router.routes:
            for method in sorted(getattr(route, "methods", None) or {"WEBSOCKET"}):
                rows.append((name, method, route.path, protected))
    return rows


def test_every_mutating_route_of_every_service_needs_the_token_and_only_the_estop_is_open() -> None:
    rows = _routes()
    assert len(rows) > 25
    open_writes = set()
    for service, method, path, protected in rows:
        sample = re.sub(r"\{[^}]+\}", "x1", path)
        needed = needs_token(method, sample, [re.compile(p) for p in protected])
        if method not in ("GET", "HEAD") and not needed:
            open_writes.add((service, method, path))
        if path.endswith("/mcap"):
            assert needed, f"{service} {path}: a recording download must need the token"
    assert open_writes == {("robot", "POST", "/estop"), ("console", "POST", "/api/estop")}
    assert {p for _, _, p in open_writes} == OPEN_PATHS


@pytest.mark.integration
def test_a_service_asked_to_listen_beyond_loopback_without_a_token_refuses_to_start(tmp_path: Path) -> None:
    argv = [sys.executable, "-m", "vlacell.tools.cli", "recorder", "--http-host", "0.0.0.0", "--http-port",
            str(free_tcp_port()), "--recordings-dir", str(tmp_path), "--no-bus.multicast-scouting"]  # fmt: skip
    done = subprocess.run(argv, capture_output=True, text=True, timeout=60, cwd=REPO)
    assert done.returncode == 1
    assert "would listen on 0.0.0.0 without a token" in done.stdout + done.stderr


@pytest.mark.integration
@pytest.mark.timeout(90)
def test_a_recorder_with_a_token_answers_401_without_it_and_works_with_it(
    tmp_path: Path, processes: Processes
) -> None:
    token_file = tmp_path / "token"
    token_file.write_text(TOKEN)
    port = free_tcp_port()
    proc, log = processes.start("-m", "vlacell.tools.cli", "recorder", "--http-port", str(port), "--recordings-dir",
                                str(tmp_path / "rec"), "--no-bus.multicast-scouting", "--http-token-file",
                                str(token_file), name="recorder")  # fmt: skip
    url = f"http://127.0.0.1:{port}"
    wait_http(f"{url}/readyz", proc=proc, log=log, timeout_s=60)
    auth = {"authorization": f"Bearer {TOKEN}"}
    with httpx.Client(base_url=url, timeout=10) as http:
        for headers in ({}, {"authorization": "Bearer not-the-token-0123456789"}):
            assert http.post("/episodes", json={"task": "t"}, headers=headers).status_code == 401
        started = http.post("/episodes", json={"task": "t"}, headers=auth)
        assert started.status_code == 201, started.text
        episode = started.json()["id"]
        assert http.post(f"/episodes/{episode}/stop", json={"outcome": "success"}).status_code == 401
        assert (
            http.post(f"/episodes/{episode}/stop", json={"outcome": "success"}, headers=auth).status_code
            == 200
        )
        assert http.get(f"/episodes/{episode}/mcap").status_code == 401
        download = http.get(f"/episodes/{episode}/mcap", headers=auth)
        assert download.status_code == 200 and download.content.startswith(b"\x89MCAP0")
        assert http.get("/episodes").status_code == 200, "reads stay open"
    assert TOKEN not in log.read_text(), "the token is never logged"
