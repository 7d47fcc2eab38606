"""The layers hold: contracts and core at the bottom, services importing only them (never each other), tools on
top; no import cycles; and each service starts with the other services' code blocked."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from tests.harness.layers import ALLOWED, SERVICES, module_name, product_files, violations
from tests.harness.paths import CAMERA_EXAMPLES, REPO


def test_the_product_respects_its_layers() -> None:
    files = product_files(REPO)
    assert len(files) > 80, "the checker sees the whole product"
    assert violations(files) == []


def test_every_product_module_is_in_a_layer() -> None:
    components = {
        ".".join(name.split(".")[:2]) for path in product_files(REPO) if (name := module_name(path))
    }
    assert components <= set(ALLOWED), components - set(ALLOWED)


def _tree(tmp_path: Path, files: dict[str, str]) -> list[Path]:
    out = []
    for rel, text in files.items():
        path = tmp_path / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text))
        out.append(path)
    return out


@pytest.mark.parametrize(
    ("rel", "text", "expected"),
    [
        (
            "services/robot/vlacell/robot/bad.py",
            "from vlacell.camera.config import CameraConfig\n",
            "vlacell.robot.bad (vlacell.robot) must not import vlacell.camera.config (vlacell.camera)",
        ),
        (
            "shared/vlacell/core/bad.py",
            "def later():\n    import vlacell.tools.launch\n",
            "vlacell.core.bad (vlacell.core) must not import vlacell.tools.launch (vlacell.tools)",
        ),
        (
            "shared/vlacell/contracts/bad.py",
            "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from vlacell.core.bus import Bus\n",
            "vlacell.contracts.bad (vlacell.contracts) must not import vlacell.core.bus (vlacell.core)",
        ),
        (
            "services/recorder/vlacell/recorder/bad.py",
            "from services.robot.api import ResetBody\n",
            "vlacell.recorder.bad imports services.robot.api (not a product module)",
        ),
        (
            "shared/vlacell/mcap/bad.py",
            "from vlacell.dataset import export\n",
            "must not import vlacell.dataset",
        ),
    ],
    ids=["service-imports-service", "lazy-core-imports-tools", "type-checking-import", "old-name", "mcap-up"],
)
def test_a_wrong_import_is_found(tmp_path: Path, rel: str, text: str, expected: str) -> None:
    good = _tree(
        tmp_path,
        {
            "shared/vlacell/contracts/topics.py": "import fnmatch\n",
            "shared/vlacell/core/bus.py": "from vlacell.contracts.topics import Topic\n",
            "services/robot/vlacell/robot/service.py": "from vlacell.core.bus import Bus\n",
            "services/camera/vlacell/camera/config.py": "X = 1\n",
            "tools/vlacell/tools/launch.py": "from vlacell.robot.service import RobotService\n",
            "shared/vlacell/dataset/export.py": "from vlacell.mcap import reader\n",
            "shared/vlacell/mcap/reader.py": "from vlacell.contracts import topics\n",
        },
    )
    assert violations(good) == [], "the positive control is clean"
    bad = _tree(tmp_path, {rel: text})
    found = violations(good + bad)
    assert len(found) == 1 and expected in found[0], found


def test_an_import_cycle_is_found(tmp_path: Path) -> None:
    files = _tree(
        tmp_path,
        {
            "services/camera/vlacell/camera/api.py": "from vlacell.camera.service import CameraService\n",
            "services/camera/vlacell/camera/service.py": "from vlacell.camera.api import make_router\n",
            "services/camera/vlacell/camera/lazy.py": "def f():\n    from vlacell.camera import api\n",
        },
    )
    assert violations(files) == ["import cycle: vlacell.camera.api -> vlacell.camera.service"]


_BLOCKER = """
import importlib.abc, sys
BLOCKED = {blocked!r}
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if any(name == b or name.startswith(b + ".") for b in BLOCKED):
            raise ImportError(f"blocked by the test: {{name}}")
        return None
sys.meta_path.insert(0, Block())
import {entry} as entry
settings = entry.load_settings(entry.{settings}, ["--http-port", "0", *{argv!r}], "test")
service = entry.{service}(settings)
router = entry.make_router(service)
loaded = sorted(m for m in sys.modules if m.startswith("vlacell."))
print("\\n".join(loaded))
"""

_ENTRIES = {
    "vlacell.camera": (
        "CameraSettings",
        "CameraService",
        ["--config-file", str(CAMERA_EXAMPLES / "twin.yaml")],
    ),
    "vlacell.robot": ("RobotSettings", "RobotService", []),
    "vlacell.recorder": ("RecorderSettings", "RecorderService", []),
    "vlacell.policy": ("PolicySettings", "PolicyService", []),
    "vlacell.console": ("ConsoleSettings", "ConsoleService", []),
}


@pytest.mark.parametrize("service", SERVICES)
def test_each_service_starts_with_the_others_blocked(service: str, tmp_path: Path) -> None:
    """The entry point imports, and the service and its routes are built, with every other service's modules
    and the tools made unimportable: its container needs only its own code and the bottom layers."""
    settings, cls, argv = _ENTRIES[service]
    blocked = [s for s in SERVICES if s != service] + ["vlacell.tools"]
    code = _BLOCKER.format(
        blocked=blocked, entry=f"{service}.main", settings=settings, service=cls, argv=argv
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path, check=False
    )
    assert out.returncode == 0, out.stderr[-3000:]
    loaded = out.stdout.split()
    assert f"{service}.service" in loaded
    assert not [m for m in loaded if any(m.startswith(b) for b in blocked)]
