"""HTTP control plane of the console (thin: validation, then the service relays or publishes).

- ``GET /``: the page; ``GET /static/{console.js,console.css}``: its assets (shipped in the package: no CDN).
- ``GET /api/state``: what the page shows (robot, episode, services' readiness, teleop), about 10 times a second.
- ``GET /api/cameras``: the camera service's cameras; ``GET /api/cameras/{name}/stream``: its MJPEG stream,
  relayed (so a laptop needs to reach the console only).
- ``GET /api/episodes``, ``POST /api/episodes`` {task, seed?, tags?}, ``POST /api/episodes/{id}/stop``
  {outcome}, ``GET /api/episodes/{id}/mcap``: the recorder's episode API, relayed (its status codes and reasons
  pass through; 502 when the recorder cannot be reached).
- ``POST /api/estop`` {reason}: latched over the bus and over the robot's HTTP (either is enough);
  ``POST /api/estop/reset``, ``POST /api/authority`` {authority}: relayed to the robot.
- ``WS /ws/teleop``: the teleop link (:meth:`ConsoleService.teleop_link`); one at a time: a second is closed
  with code 4409 and the reason.
Bodies are validated by pydantic: 422 with the reason.
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import AsyncIterator
from importlib import resources
from typing import Any, Literal

import httpx
from fastapi import APIRouter, HTTPException, WebSocket, WebSocketDisconnect
from fastapi.responses import HTMLResponse, JSONResponse, Response, StreamingResponse
from pydantic import BaseModel, ConfigDict, Field

from vlacell.console.service import ConsoleService, TeleopBusy
from vlacell.contracts.messages import ControlAuthority

#: the page's assets and their media types
ASSETS = {"console.js": "text/javascript", "console.css": "text/css"}
_NAME = r"^[A-Za-z0-9_.\-]{1,128}$"


def _asset(name: str) -> bytes:
    return (resources.files("vlacell.console") / "static" / name).read_bytes()


class StartBody(BaseModel):
    """Start an episode from the page: the prompt, and on the twin a scene drawn from ``seed``."""

    model_config = ConfigDict(extra="forbid")
    task: str = Field(min_length=1, max_length=1000)
    seed: int | None = Field(default=None, ge=0, lt=2**63)
    tags: list[str] = Field(default_factory=lambda: ["console"], max_length=32)


class StopBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    outcome: Literal["success", "failure", "aborted"]
    notes: str = Field(default="", max_length=2000)


class EstopBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    reason: str = Field(default="E-stop button on the console", min_length=1, max_length=200)


class AuthorityBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    authority: ControlAuthority


def _relay(response: httpx.Response) -> Response:
    """The other service's answer, as it was (JSON bodies stay JSON)."""
    media = response.headers.get("content-type", "application/json")
    return Response(response.content, status_code=response.status_code, media_type=media)


def make_router(service: ConsoleService) -> APIRouter:
    """Routes bound to ``service``."""
    router = APIRouter(tags=["console"])

    async def forward(target: str, method: str, path: str, body: Any = None) -> Response:
        try:
            return _relay(await service.forward(target, method, path, body))
        except httpx.HTTPError as exc:
            raise HTTPException(502, f"the {target} service cannot be reached: {type(exc).__name__}") from exc

    @router.get("/", response_class=HTMLResponse)
    async def page() -> HTMLResponse:
        return HTMLResponse(_asset("index.html").decode("utf-8"), headers={"Cache-Control": "no-store"})

    @router.get("/static/{name}")
    async def static(name: str) -> Response:
        if name not in ASSETS:
            raise HTTPException(404, f"no asset {name!r}")
        return Response(_asset(name), media_type=ASSETS[name], headers={"Cache-Control": "no-store"})

    @router.get("/api/state")
    async def state() -> dict[str, Any]:
        return service.snapshot()

    @router.get("/api/cameras")
    async def cameras() -> Response:
        return await forward("camera", "GET", "/cameras")

    async def relay_stream(target: str, url: str, headers: dict[str, str]) -> StreamingResponse | Response:
        """``GET url`` streamed through (an MJPEG stream, a recording): never held in memory whole."""
        assert service.http is not None
        request = service.http.build_request("GET", url, timeout=httpx.Timeout(5.0, read=None))
        try:
            upstream = await service.http.send(request, stream=True)
        except httpx.HTTPError as exc:
            raise HTTPException(502, f"the {target} service cannot be reached: {type(exc).__name__}") from exc
        if upstream.status_code != 200:
            await upstream.aread()
            await upstream.aclose()
            return _relay(upstream)

        async def parts() -> AsyncIterator[bytes]:
            try:
                async for chunk in upstream.aiter_raw():
                    yield chunk
            except httpx.HTTPError:
                return  # the service went away mid-stream: the page shows the last frame and retries
            finally:
                await upstream.aclose()

        return StreamingResponse(parts(), media_type=upstream.headers.get("content-type"),
                                 headers={"Cache-Control": "no-store", **headers})  # fmt: skip

    @router.get("/api/cameras/{name}/stream", response_model=None)
    async def camera_stream(name: str) -> StreamingResponse | Response:
        if not _valid(name):
            raise HTTPException(422, "camera names are letters, digits, '_', '-' and '.'")
        return await relay_stream("camera", f"{service.settings.camera_url}/cameras/{name}/stream", {})

    @router.get("/api/episodes")
    async def episodes() -> Response:
        return await forward("recorder", "GET", "/episodes")

    @router.post("/api/episodes", response_model=None)
    async def start(body: StartBody) -> Response:
        request: dict[str, Any] = {"task": body.task, "tags": body.tags}
        if body.seed is not None:
            request["scenario"] = {"random": {"seed": body.seed}}
        return await forward("recorder", "POST", "/episodes", request)

    @router.post("/api/episodes/{episode_id}/stop", response_model=None)
    async def stop(episode_id: str, body: StopBody) -> Response:
        if not _valid(episode_id):
            raise HTTPException(422, "episode ids are letters, digits, '_', '-' and '.'")
        return await forward("recorder", "POST", f"/episodes/{episode_id}/stop", body.model_dump())

    @router.get("/api/episodes/{episode_id}/mcap", response_model=None)
    async def download(episode_id: str) -> StreamingResponse | Response:
        if not _valid(episode_id):
            raise HTTPException(422, "episode ids are letters, digits, '_', '-' and '.'")
        url = f"{service.settings.recorder_url}/episodes/{episode_id}/mcap"
        return await relay_stream(
            "recorder", url, {"Content-Disposition": f'attachment; filename="{episode_id}.mcap"'}
        )

    @router.post("/api/estop")
    async def estop(body: EstopBody | None = None) -> JSONResponse:
        reason = (body or EstopBody()).reason
        service.estop(reason)
        over_http = "sent"
        try:
            answer = await service.forward("robot", "POST", "/estop", {"reason": reason})
            over_http = "latched" if answer.status_code == 200 else f"HTTP {answer.status_code}"
        except httpx.HTTPError as exc:
            over_http = f"unreachable ({type(exc).__name__})"
        return JSONResponse({"estop": "sent", "bus": "sent", "robot_http": over_http})

    @router.post("/api/estop/reset", response_model=None)
    async def estop_reset() -> Response:
        return await forward("robot", "POST", "/estop/reset")

    @router.post("/api/authority", response_model=None)
    async def authority(body: AuthorityBody) -> Response:
        return await forward("robot", "POST", "/authority", {"authority": body.authority.value})

    @router.websocket("/ws/teleop")
    async def teleop(socket: WebSocket) -> None:
        await socket.accept()
        peer = f"{socket.client.host}:{socket.client.port}" if socket.client else "unknown"
        try:
            await service.teleop_link(socket.receive_text, socket.send_json, peer)
        except TeleopBusy as exc:
            await socket.close(code=4409, reason=str(exc)[:120])
        except WebSocketDisconnect:
            pass
        else:  # pragma: no cover - teleop_link returns only by raising
            with contextlib.suppress(RuntimeError):
                await socket.close()

    return router


def _valid(name: str) -> bool:
    return re.match(_NAME, name) is not None
