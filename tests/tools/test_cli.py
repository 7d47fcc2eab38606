"""The ``vlacell`` command line."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from vlacell.tools.cli import COMMANDS, main


def test_help_lists_every_command() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "vlacell.tools.cli", "--help"], capture_output=True, text=True, check=True
    )
    for name in COMMANDS:
        assert name in out.stdout


def test_every_command_resolves_to_a_callable() -> None:
    for command in COMMANDS.values():
        assert callable(command.load())


def test_unknown_command_is_a_usage_error() -> None:
    with pytest.raises(SystemExit) as exc:
        main(["teleport"])
    assert exc.value.code == 2


def test_topics_json_lists_the_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["topics", "--cell", "lab", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert {r["key"] for r in rows} >= {"vlacell/lab/robot/state", "vlacell/lab/camera/device/*"}


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_bus_check_passes_end_to_end() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "vlacell.tools.cli", "bus-check", "--count", "20", "--log-level", "WARNING"],
        capture_output=True, text=True, timeout=100, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert out.returncode == 0, out.stdout + out.stderr
    assert "bus check passed" in out.stdout
    assert "echo service stopped (exit 0)" in out.stdout
