"""The console's HTTP API without a network: its routes relay to the recorder, camera and robot control planes
(here a mock transport that records what it was asked), validate what the page sends, and say clearly when a
service cannot be reached. The page and its assets are served from the package."""

from __future__ import annotations

import json
from collections.abc import AsyncIterator, Callable

import httpx
import pytest
from fastapi import FastAPI

from vlacell.console.api import make_router
from vlacell.console.service import ConsoleService
from vlacell.console.settings import ConsoleSettings

Handler = Callable[[httpx.Request], httpx.Response]


class Upstream:
    """The other services: answers by (method, path) and the requests seen."""

    def __init__(self) -> None:
        self.seen: list[httpx.Request] = []
        self.answers: dict[tuple[str, str], httpx.Response] = {}
        self.down: set[str] = set()

    def __call__(self, request: httpx.Request) -> httpx.Response:
        self.seen.append(request)
        if request.url.port is not None and str(request.url.port) in self.down:
            raise httpx.ConnectError("connection refused", request=request)
        return self.answers.get(
            (request.method, request.url.path), httpx.Response(404, json={"detail": "nope"})
        )


@pytest.fixture
def upstream() -> Upstream:
    return Upstream()


@pytest.fixture
async def client(upstream: Upstream) -> AsyncIterator[httpx.AsyncClient]:
    settings = ConsoleSettings(robot_url="http://robot:8003", camera_url="http://camera:8001",
                               recorder_url="http://recorder:8004", policy_url="http://policy:8002")  # fmt: skip
    service = ConsoleService(settings, http=httpx.AsyncClient(transport=httpx.MockTransport(upstream)))
    app = FastAPI()
    app.include_router(make_router(service))
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://console") as c:
        yield c


async def test_the_page_and_its_assets_ship_in_the_package(client: httpx.AsyncClient) -> None:
    page = await client.get("/")
    assert page.status_code == 200 and '<script src="/static/console.js">' in page.text
    script = await client.get("/static/console.js")
    assert script.status_code == 200 and script.headers["content-type"].startswith("text/javascript")
    assert "getGamepads" in script.text
    assert (await client.get("/static/console.css")).status_code == 200
    assert (await client.get("/static/secrets.txt")).status_code == 404
    assert "http" not in "".join(
        line for line in page.text.splitlines() if "src=" in line or "href=" in line
    ), "no asset from elsewhere (no CDN)"


async def test_a_start_from_the_page_becomes_the_recorder_s_request(
    client: httpx.AsyncClient, upstream: Upstream
) -> None:
    upstream.answers[("POST", "/episodes")] = httpx.Response(201, json={"id": "ep-1", "task": "t"})
    answer = await client.post("/api/episodes", json={"task": "Pick up the green cube.", "seed": 3})
    assert answer.status_code == 201 and answer.json()["id"] == "ep-1"
    sent = upstream.seen[-1]
    assert str(sent.url) == "http://recorder:8004/episodes"
    assert json.loads(sent.content) == {"task": "Pick up the green cube.", "tags": ["console"],
                                        "scenario": {"random": {"seed": 3}}}  # fmt: skip
    await client.post("/api/episodes", json={"task": "no seed"})
    assert "scenario" not in json.loads(upstream.seen[-1].content), "no seed: the current scene"


@pytest.mark.parametrize(
    ("path", "body", "field"),
    [
        ("/api/episodes", {"task": ""}, "task"),
        ("/api/episodes", {"task": "t", "seed": -1}, "seed"),
        ("/api/episodes", {"task": "t", "robot": "fast"}, "robot"),
        ("/api/episodes/ep-1/stop", {"outcome": "great"}, "outcome"),
        ("/api/authority", {"authority": "console"}, "authority"),
        ("/api/estop", {"reason": ""}, "reason"),
    ],
    ids=["empty-task", "negative-seed", "unknown-field", "bad-outcome", "bad-authority", "empty-reason"],
)
async def test_bad_input_is_refused_with_the_reason_and_never_relayed(
    client: httpx.AsyncClient, upstream: Upstream, path: str, body: dict[str, object], field: str
) -> None:
    answer = await client.post(path, json=body)
    assert answer.status_code == 422
    assert field in json.dumps(answer.json()["detail"])
    assert upstream.seen == []


async def test_the_recorder_s_refusals_pass_through_and_an_unreachable_one_is_named(
    client: httpx.AsyncClient, upstream: Upstream
) -> None:
    upstream.answers[("POST", "/episodes")] = httpx.Response(
        409, json={"detail": "an episode is running", "running_id": "ep-0"}
    )
    answer = await client.post("/api/episodes", json={"task": "t"})
    assert answer.status_code == 409 and answer.json()["running_id"] == "ep-0"
    upstream.down.add("8004")
    answer = await client.post("/api/episodes/ep-0/stop", json={"outcome": "success"})
    assert answer.status_code == 502 and "recorder service cannot be reached" in answer.json()["detail"]
    upstream.down.clear()
    upstream.answers[("POST", "/episodes/ep-0/stop")] = httpx.Response(
        200, json={"id": "ep-0", "outcome": "success"}
    )
    answer = await client.post("/api/episodes/ep-0/stop", json={"outcome": "success"})
    assert answer.status_code == 200, "positive control: the same stop goes through once the recorder is back"
    assert json.loads(upstream.seen[-1].content) == {"outcome": "success", "notes": ""}


async def test_a_recording_downloads_as_a_stream_with_its_name(
    client: httpx.AsyncClient, upstream: Upstream
) -> None:
    upstream.answers[("GET", "/episodes/ep-7/mcap")] = httpx.Response(
        200,
        stream=httpx.ByteStream(b"\x89MCAP0\r\n" + b"x" * 10_000),
        headers={"content-type": "application/x-mcap"},
    )
    answer = await client.get("/api/episodes/ep-7/mcap")
    assert answer.status_code == 200 and answer.content.startswith(b"\x89MCAP0")
    assert answer.headers["content-disposition"] == 'attachment; filename="ep-7.mcap"'
    upstream.answers[("GET", "/episodes/ep-8/mcap")] = httpx.Response(409, json={"detail": "still recording"})
    assert (await client.get("/api/episodes/ep-8/mcap")).status_code == 409
    assert (await client.get("/api/episodes/ep%20x/mcap")).status_code == 422


async def test_the_authority_switch_and_estop_reset_go_to_the_robot(
    client: httpx.AsyncClient, upstream: Upstream
) -> None:
    upstream.answers[("POST", "/authority")] = httpx.Response(
        200, json={"authority": "teleop", "changed": True}
    )
    upstream.answers[("POST", "/estop/reset")] = httpx.Response(200, json={"estop": "reset"})
    assert (await client.post("/api/authority", json={"authority": "teleop"})).json()["authority"] == "teleop"
    assert json.loads(upstream.seen[-1].content) == {"authority": "teleop"}
    assert str(upstream.seen[-1].url) == "http://robot:8003/authority"
    assert (await client.post("/api/estop/reset")).json() == {"estop": "reset"}


async def test_the_state_before_anything_arrived_says_so(client: httpx.AsyncClient) -> None:
    state = (await client.get("/api/state")).json()
    assert state["robot"] is None and state["episode"] is None and state["services"] == {}
    assert state["teleop"]["connected"] is False and state["teleop"]["mapping_announced"] is False
