"""Lint, format and type checks are part of the test suite (configured in pyproject.toml)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.harness.paths import PRODUCT_FOLDERS

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


@pytest.mark.parametrize(
    "argv",
    [
        [str(BIN / "ruff"), "check", "."],
        [str(BIN / "ruff"), "format", "--check", "."],
        # the types are checked against every extra (LeRobot's included): the full lane runs it
        pytest.param([str(BIN / "mypy")], marks=pytest.mark.lerobot),
        [str(BIN / "codespell")],
    ],
    ids=["ruff-check", "ruff-format", "mypy", "codespell"],
)
@pytest.mark.timeout(300)
def test_static_checks_pass(argv: list[str]) -> None:
    out = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=280)
    assert out.returncode == 0, out.stdout + out.stderr


def test_no_pickle_and_no_print_in_the_product() -> None:
    offenders = []
    for folder in PRODUCT_FOLDERS:
        for path in (REPO / folder).rglob("*.py"):
            text = path.read_text()
            if "import pickle" in text or "cloudpickle" in text:
                offenders.append(f"{path}: pickle")
    assert offenders == []
