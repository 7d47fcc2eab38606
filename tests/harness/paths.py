"""Where things are in the repository (tests run from any working directory)."""

from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
CAMERA_EXAMPLES = REPO / "services" / "camera" / "vlacell" / "camera" / "examples"
POLICY_EXAMPLES = REPO / "services" / "policy" / "vlacell" / "policy" / "examples"
#: the folders holding product code (each a source root of the ``vlacell`` namespace, or several)
PRODUCT_FOLDERS = ("shared", "services", "tools")
