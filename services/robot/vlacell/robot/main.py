"""``vlacell robot``: run the robot service until SIGTERM/SIGINT."""

from __future__ import annotations

from collections.abc import Sequence

from vlacell.core.http import run_service
from vlacell.core.settings import load_settings
from vlacell.robot.api import make_router
from vlacell.robot.service import RobotService
from vlacell.robot.settings import RobotSettings


def main(argv: Sequence[str] | None = None) -> int:
    """Parse settings (environment + ``argv``), build the backend, serve."""
    settings = load_settings(RobotSettings, argv, "vlacell robot")
    service = RobotService(settings)
    return run_service(service, settings, make_router(service))
