"""``vlacell camera``: run the camera service until SIGTERM/SIGINT.

``vlacell camera --config-file services/camera/examples/synthetic.yaml`` (or ``--cameras '[...]'``).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from services.camera.config import CameraConfigError
from services.camera.service import CameraService
from services.camera.settings import CameraSettings
from shared.runtime import run_service
from shared.settings import load_settings


def main(argv: Sequence[str] | None = None) -> int:
    """Parse settings (environment + ``argv``), load the cameras, serve. Exit status 2 for unusable settings
    or camera configuration (the reasons go to stderr)."""
    settings = load_settings(CameraSettings, argv, "vlacell camera")
    try:
        service = CameraService(settings)
    except CameraConfigError as exc:
        sys.stderr.write(f"vlacell camera: {exc}\n")
        return 2
    return run_service(service, settings)
