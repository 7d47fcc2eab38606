"""HTTP control plane of the policy service (thin): ``GET /info``, what the policy is and does."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from vlacell.policy.service import PolicyService


def make_router(service: PolicyService) -> APIRouter:
    """Routes bound to ``service``."""
    router = APIRouter(tags=["policy"])

    @router.get("/info")
    async def info() -> dict[str, Any]:
        """The runner, its features and timing, counters, and the current episode."""
        return service.info()

    return router
