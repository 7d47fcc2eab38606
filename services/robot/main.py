"""``vlacell robot``: run the robot service until SIGTERM/SIGINT."""

from __future__ import annotations

from collections.abc import Sequence

from services.robot.service import RobotService
from services.robot.settings import RobotSettings
from shared.runtime import run_service
from shared.settings import load_settings


def main(argv: Sequence[str] | None = None) -> int:
    """Parse settings (environment + ``argv``), build the backend, serve."""
    settings = load_settings(RobotSettings, argv, "vlacell robot")
    return run_service(RobotService(settings), settings)
