"""``vlacell camera``: run the camera service until SIGTERM/SIGINT.

``vlacell camera --config-file services/camera/vlacell/camera/examples/synthetic.yaml`` (or ``--cameras '[...]'``).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from vlacell.camera.api import make_router
from vlacell.camera.config import CameraConfigError
from vlacell.camera.service import CameraService
from vlacell.camera.settings import CameraSettings
from vlacell.core.http import run_service
from vlacell.core.settings import load_settings


def main(argv: Sequence[str] | None = None) -> int:
    """Parse settings (environment + ``argv``), load the cameras, serve. Exit status 2 for unusable settings
    or camera configuration (the reasons go to stderr)."""
    settings = load_settings(CameraSettings, argv, "vlacell camera")
    try:
        service = CameraService(settings)
    except CameraConfigError as exc:
        sys.stderr.write(f"vlacell camera: {exc}\n")
        return 2
    return run_service(service, settings, make_router(service))
