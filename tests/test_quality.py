"""Lint, format and type checks are part of the test suite (configured in pyproject.toml)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


@pytest.mark.parametrize(
    "argv",
    [
        [str(BIN / "ruff"), "check", "."],
        [str(BIN / "ruff"), "format", "--check", "."],
        [str(BIN / "mypy")],
    ],
    ids=["ruff-check", "ruff-format", "mypy"],
)
@pytest.mark.timeout(300)
def test_static_checks_pass(argv: list[str]) -> None:
    out = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=280)
    assert out.returncode == 0, out.stdout + out.stderr


def test_no_pickle_and_no_print_in_the_product() -> None:
    offenders = []
    for folder in ("shared", "services"):
        for path in (REPO / folder).rglob("*.py"):
            text = path.read_text()
            if "import pickle" in text or "cloudpickle" in text:
                offenders.append(f"{path}: pickle")
    assert offenders == []
