"""HTTP control plane of the robot service (thin: validation and hand-over to the control thread).

- ``GET /state``: the latest published ``RobotState`` (what was applied), 503 before the first tick.
- ``POST /estop`` {reason}: latch the e-stop (the arm decelerates at the stop limits and holds).
- ``POST /estop/reset``: clear a latched e-stop (the only way to).
- ``POST /reset`` {scenario? | random: {seed, n_cubes, cube_colors, box_color, box_shape, start_jitter_rad}}: twin only:
  reset the scene to an explicit scenario or one drawn from a seed (reproducible); the configured scenario if
  the body is empty. 409 on a real robot, 422 with the reason for an invalid scenario.
- ``GET /scenario``: twin only: the current scenario.
- ``GET /authority``, ``POST /authority`` {authority: policy | teleop}: who may move the arm (exactly one at a
  time; the arm holds at every change, so nothing the previous authority queued moves it afterwards).
"""

from __future__ import annotations

import asyncio
from typing import Any

from fastapi import APIRouter, HTTPException
from pydantic import BaseModel, ConfigDict, Field

from vlacell.contracts.messages import ControlAuthority
from vlacell.contracts.scenario import ScenarioRequest
from vlacell.robot.service import RobotService


class EstopBody(BaseModel):
    """Why the e-stop is triggered (kept in the state and logs)."""

    model_config = ConfigDict(extra="forbid")
    reason: str = Field(default="requested over HTTP", min_length=1, max_length=200)


class AuthorityBody(BaseModel):
    """Who is to have the arm."""

    model_config = ConfigDict(extra="forbid")
    authority: ControlAuthority


def make_router(service: RobotService) -> APIRouter:
    """Routes bound to ``service``."""
    router = APIRouter(tags=["robot"])

    def _loop() -> Any:
        if service.loop is None:
            raise HTTPException(503, "control loop not running")
        return service.loop

    @router.get("/state")
    async def state() -> dict[str, Any]:
        if service.latest is None:
            raise HTTPException(503, "no state yet")
        return service.latest.model_dump(mode="json")

    @router.post("/estop")
    async def estop(body: EstopBody | None = None) -> dict[str, Any]:
        box = _loop().mailbox
        with box.lock:
            box.estop = (body or EstopBody()).reason
        return {"estop": "latched", "reason": box.estop}

    @router.post("/estop/reset")
    async def estop_reset() -> dict[str, str]:
        box = _loop().mailbox
        with box.lock:
            box.estop_reset = True
        return {"estop": "reset"}

    @router.post("/reset")
    async def reset(body: ScenarioRequest | None = None) -> dict[str, Any]:
        sim = service.sim
        if sim is None:
            raise HTTPException(409, "scenario reset exists only in the twin")
        try:
            scenario = (body or ScenarioRequest()).resolve()
        except ValueError as exc:  # a draw the options make impossible
            raise HTTPException(422, f"invalid scenario: {exc}") from exc
        future = _loop().mailbox.run_on_control_thread(lambda _backend: sim.reset_scenario(scenario))
        shown = await asyncio.wait_for(asyncio.wrap_future(future), 10.0)
        return {"scenario": shown.model_dump(mode="json")}

    @router.get("/scenario")
    async def scenario() -> dict[str, Any]:
        sim = service.sim
        if sim is None:
            raise HTTPException(409, "scenarios exist only in the twin")
        return sim.scenario.model_dump(mode="json")

    @router.get("/authority")
    async def authority() -> dict[str, Any]:
        return {"authority": service.authority, "commands_refused": dict(service.commands_refused)}

    @router.post("/authority")
    async def set_authority(body: AuthorityBody) -> dict[str, Any]:
        _loop()
        changed = service.set_authority(body.authority)
        return {"authority": service.authority, "changed": changed}

    return router
