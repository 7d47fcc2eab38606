"""``vlacell recorder``: run the recorder service until SIGTERM/SIGINT."""

from __future__ import annotations

from collections.abc import Sequence

from services.recorder.service import RecorderService
from services.recorder.settings import RecorderSettings
from shared.runtime import run_service
from shared.settings import load_settings


def main(argv: Sequence[str] | None = None) -> int:
    """Parse settings (environment + ``argv``), recover crashed recordings, serve."""
    settings = load_settings(RecorderSettings, argv, "vlacell recorder")
    return run_service(RecorderService(settings), settings)
