"""``vlacell policy``: run the policy service until SIGTERM/SIGINT (``--policy-path DIR`` for a checkpoint)."""

from __future__ import annotations

from collections.abc import Sequence

from services.policy.service import PolicyService
from services.policy.settings import PolicySettings
from shared.runtime import run_service
from shared.settings import load_settings


def main(argv: Sequence[str] | None = None) -> int:
    """Parse settings (environment + ``argv``), build the runner, serve."""
    settings = load_settings(PolicySettings, argv, "vlacell policy")
    return run_service(PolicyService(settings), settings)
