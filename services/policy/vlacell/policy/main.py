"""``vlacell policy``: run the policy service until SIGTERM/SIGINT (``--policy-path DIR`` for a checkpoint)."""

from __future__ import annotations

from collections.abc import Sequence

from vlacell.core.http import run_service
from vlacell.core.settings import load_settings
from vlacell.policy.api import make_router
from vlacell.policy.service import PolicyService
from vlacell.policy.settings import PolicySettings


def main(argv: Sequence[str] | None = None) -> int:
    """Parse settings (environment + ``argv``), build the runner, serve."""
    settings = load_settings(PolicySettings, argv, "vlacell policy")
    service = PolicyService(settings)
    return run_service(service, settings, make_router(service))
