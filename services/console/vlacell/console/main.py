"""``vlacell console``: run the operator console until SIGTERM/SIGINT."""

from __future__ import annotations

from collections.abc import Sequence

from vlacell.console.api import make_router
from vlacell.console.service import ConsoleService
from vlacell.console.settings import ConsoleSettings
from vlacell.core.http import run_service
from vlacell.core.settings import load_settings


def main(argv: Sequence[str] | None = None) -> int:
    """Parse settings (environment + ``argv``), serve the console page and its API."""
    settings = load_settings(ConsoleSettings, argv, "vlacell console")
    service = ConsoleService(settings)
    return run_service(service, settings, make_router(service))
