"""``vlacell recorder``: run the recorder service until SIGTERM/SIGINT."""

from __future__ import annotations

from collections.abc import Sequence

from vlacell.core.http import run_service
from vlacell.core.settings import load_settings
from vlacell.recorder.api import make_router
from vlacell.recorder.service import RecorderService
from vlacell.recorder.settings import RecorderSettings


def main(argv: Sequence[str] | None = None) -> int:
    """Parse settings (environment + ``argv``), recover crashed recordings, serve."""
    settings = load_settings(RecorderSettings, argv, "vlacell recorder")
    service = RecorderService(settings)
    return run_service(service, settings, make_router(service))
