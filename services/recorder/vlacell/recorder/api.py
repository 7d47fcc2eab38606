"""HTTP control plane of the recorder (thin: validation, then the service does the work).

- ``POST /episodes`` {task, scenario?, tags?} -> 201 with the episode; 409 {detail, running_id} while one runs;
  507 when the recording cannot be created (the episode is listed as ``failed`` with the reason).
  ``scenario`` (twin only) is what the robot resets to: ``{"random": {"seed": 3, ...}}`` or an explicit scenario
  (the body of the robot's ``POST /reset``'s ``scenario``).
- ``POST /episodes/{id}/stop`` {outcome: success | failure | aborted, notes?} -> the finished episode; 404 unknown,
  409 not running.
- ``GET /episodes`` (newest first), ``GET /episodes/{id}`` (metadata, duration, messages per topic, file size),
  ``GET /episodes/{id}/mcap`` (the file; 409 while it is being recorded).
Bodies are validated by pydantic: 422 with the reason.
"""

from __future__ import annotations

from typing import Any, Literal

from fastapi import APIRouter, HTTPException
from fastapi.responses import FileResponse, JSONResponse
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from vlacell.contracts.messages import Outcome
from vlacell.contracts.scenario import ScenarioRequest
from vlacell.recorder.service import EpisodeConflict, EpisodeNotFound, RecorderService, StorageError


class StartBody(BaseModel):
    """Start an episode."""

    model_config = ConfigDict(extra="forbid")
    task: str = Field(min_length=1, max_length=1000, description="the prompt the policy is given")
    scenario: ScenarioRequest | None = Field(
        default=None, description='twin only: {"random": {"seed": 3}}, {"scenario": {...}} or a scenario'
    )
    tags: list[str] = Field(default_factory=list, max_length=32)

    @field_validator("scenario", mode="before")
    @classmethod
    def _wrap(cls, value: Any) -> Any:
        """A bare scenario (its fields at the top) is accepted as ``{"scenario": ...}``."""
        if isinstance(value, dict) and not {"scenario", "random"} & set(value):
            return {"scenario": value}
        return value

    @model_validator(mode="after")
    def _check(self) -> StartBody:
        if any(not 0 < len(tag) <= 64 for tag in self.tags):
            raise ValueError("tags must be 1-64 characters each")
        return self


class StopBody(BaseModel):
    """Stop the running episode."""

    model_config = ConfigDict(extra="forbid")
    outcome: Literal["success", "failure", "aborted"]
    notes: str = Field(default="", max_length=2000)


def make_router(service: RecorderService) -> APIRouter:
    """Routes bound to ``service``."""
    router = APIRouter(tags=["episodes"])

    def conflict(exc: EpisodeConflict) -> JSONResponse:
        return JSONResponse({"detail": str(exc), "running_id": exc.running_id}, status_code=409)

    @router.post("/episodes", status_code=201, response_model=None)
    async def start(body: StartBody) -> dict[str, Any] | JSONResponse:
        try:
            info = await service.start_episode(body.task, body.scenario, body.tags)
        except EpisodeConflict as exc:
            return conflict(exc)
        except StorageError as exc:
            return JSONResponse(
                {"detail": f"cannot record: {exc}", "episode": exc.info.public()}, status_code=507
            )
        return info.public()

    @router.post("/episodes/{episode_id}/stop", response_model=None)
    async def stop(episode_id: str, body: StopBody) -> dict[str, Any] | JSONResponse:
        try:
            info = await service.stop_episode(episode_id, Outcome(body.outcome), body.notes)
        except EpisodeNotFound as exc:
            raise HTTPException(404, f"no episode {episode_id!r}") from exc
        except EpisodeConflict as exc:
            return conflict(exc)
        return info.public()

    @router.get("/episodes")
    async def listing() -> dict[str, Any]:
        current = service.current
        return {
            "running": current.id if current else None,
            "episodes": [service.get(e.id).public() for e in service.store.listing()],
        }

    @router.get("/episodes/{episode_id}")
    async def show(episode_id: str) -> dict[str, Any]:
        try:
            return service.get(episode_id).public()
        except EpisodeNotFound as exc:
            raise HTTPException(404, f"no episode {episode_id!r}") from exc

    @router.get("/episodes/{episode_id}/mcap", response_model=None)
    async def download(episode_id: str) -> FileResponse | JSONResponse:
        try:
            info = service.get(episode_id)
        except EpisodeNotFound as exc:
            raise HTTPException(404, f"no episode {episode_id!r}") from exc
        if service.current is not None and service.current.id == episode_id:
            return JSONResponse(
                {"detail": "the episode is still being recorded", "running_id": episode_id}, 409
            )
        path = service.store.mcap_path(episode_id)
        if not path.is_file():
            raise HTTPException(404, f"episode {episode_id!r} has no recording file ({info.status})")
        return FileResponse(path, media_type="application/x-mcap", filename=path.name)

    return router
