"""scripts/image_install.py, the Dockerfile's installer: the requirements it reads, the CA secret, the pip
commands of its two steps (pip itself is replaced by a recorder: these tests install nothing)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import tomllib
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

from tests.conftest import REPO


def _load() -> ModuleType:
    spec = importlib.util.spec_from_file_location("image_install", REPO / "scripts" / "image_install.py")
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


install = _load()
PYPROJECT: dict[str, Any] = tomllib.loads((REPO / "pyproject.toml").read_text())
CORE: list[str] = PYPROJECT["project"]["dependencies"]
EXTRAS: dict[str, list[str]] = PYPROJECT["project"]["optional-dependencies"]


@pytest.mark.parametrize("extra", ["camera", "robot", "policy", "recorder", "console"])
def test_a_service_gets_the_core_and_its_extra(extra: str) -> None:
    assert install.requirements(PYPROJECT, extra) == CORE + EXTRAS[extra]


def test_the_core_alone_for_the_router() -> None:
    assert install.requirements(PYPROJECT, "") == CORE


def test_references_to_the_projects_own_extras_are_expanded_once() -> None:
    wanted = install.requirements(PYPROJECT, "all")
    assert not [r for r in wanted if r.lower().startswith("vlacell")]
    expected = list(CORE)
    for group in ("camera", "robot", "policy", "recorder", "eval", "console"):
        expected += [r for r in EXTRAS[group] if r not in expected]
    assert wanted == expected
    assert wanted.count("pyyaml>=6") == 1, "camera and eval both ask for it"
    assert "ur-rtde>=1.6; python_version < '3.13'" in wanted, "markers are pip's to evaluate"


def test_self_references_by_any_spelling_and_cycles() -> None:
    doc = {"project": {"name": "Vla_Cell", "dependencies": ["a"],
                       "optional-dependencies": {"x": ["b", "vla-cell[y]"], "y": ["c", "VLA.cell [x]"],
                                                 "z": ["other[x]"]}}}  # fmt: skip
    assert install.requirements(doc, "x") == ["a", "b", "c"]
    assert install.requirements(doc, "z") == ["a", "other[x]"], "another project's extras are pip's"


def test_an_unknown_extra_is_a_usage_error() -> None:
    with pytest.raises(install.UsageError, match="no optional-dependency group 'gpu'"):
        install.requirements(PYPROJECT, "gpu")


class Recorder:
    """Stands in for subprocess.run: records each command, fails the one whose argv[1] is ``fail``."""

    def __init__(self, fail: str | None = None) -> None:
        self.calls: list[tuple[list[str], dict[str, str] | None]] = []
        self.fail = fail

    def __call__(self, command: list[str], check: bool = False, env: Any = None, **_: Any) -> Any:
        self.calls.append(([str(c) for c in command], env))
        if self.fail is not None and len(command) > 1 and command[1] == self.fail:
            raise subprocess.CalledProcessError(3, command)
        return subprocess.CompletedProcess(command, 0)


@pytest.fixture
def recorder(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Recorder:
    fake = Recorder()
    monkeypatch.setattr(install.subprocess, "run", fake)
    monkeypatch.setattr(install, "CA_SECRET", tmp_path / "ca_bundle")
    monkeypatch.delenv("TORCH_INDEX_URL", raising=False)
    monkeypatch.delenv("PIP_CERT", raising=False)
    return fake


def test_deps_makes_the_venv_and_installs_the_requirements(recorder: Recorder, tmp_path: Path) -> None:
    venv = tmp_path / "venv"
    code = install.main(["deps", "robot", "--pyproject", str(REPO / "pyproject.toml"), "--venv", str(venv)])
    assert code == 0
    (make, _), (pip, env) = recorder.calls
    assert make == [sys.executable, "-m", "venv", str(venv)]
    assert pip == [str(venv / "bin" / "pip"), "install", *CORE, *EXTRAS["robot"]]
    assert env is not None and "PIP_CERT" not in env, "no secret given: pip's own trust store"


def test_the_ca_secret_counts_only_when_it_is_not_empty(recorder: Recorder, tmp_path: Path) -> None:
    secret = tmp_path / "ca_bundle"
    secret.write_bytes(b"")
    assert "PIP_CERT" not in install.pip_environment(), "compose's default secret is an empty file"
    secret.write_bytes(b"-----BEGIN CERTIFICATE-----\n")
    assert install.pip_environment()["PIP_CERT"] == str(secret)


def test_project_installs_the_one_wheel_then_runs_the_entry_point(
    recorder: Recorder, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    venv, wheels = tmp_path / "venv", tmp_path / "wheels"
    (venv / "bin").mkdir(parents=True)
    (venv / "bin" / "pip").touch()  # the deps step made it: not made again
    wheels.mkdir()
    wheel = wheels / "vlacell-0.1.0-py3-none-any.whl"
    wheel.touch()
    monkeypatch.setenv("TORCH_INDEX_URL", "https://example.org/whl/cu128")
    assert install.main(["project", "policy", "--wheels", str(wheels), "--venv", str(venv)]) == 0
    (pip, _), (check, _) = recorder.calls
    assert pip == [str(venv / "bin" / "pip"), "install", "--extra-index-url", "https://example.org/whl/cu128",
                   f"{wheel}[policy]"]  # fmt: skip
    assert check == [str(venv / "bin" / "vlacell"), "--help"]
    recorder.calls.clear()
    monkeypatch.delenv("TORCH_INDEX_URL")
    assert install.main(["project", "", "--wheels", str(wheels), "--venv", str(venv)]) == 0
    assert recorder.calls[0][0][-1] == str(wheel), "the core: no extra brackets"


def test_no_single_wheel_and_failing_pip_are_reported(
    recorder: Recorder, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    wheels = tmp_path / "wheels"
    wheels.mkdir()
    assert install.main(["project", "robot", "--wheels", str(wheels), "--venv", str(tmp_path / "v")]) == 2
    assert "expected one vlacell wheel" in capsys.readouterr().err
    assert recorder.calls == [], "nothing ran"
    (wheels / "vlacell-0.1.0-py3-none-any.whl").touch()
    recorder.fail = "install"
    assert install.main(["project", "robot", "--wheels", str(wheels), "--venv", str(tmp_path / "v")]) == 3
    err = capsys.readouterr().err
    assert f"{tmp_path / 'v' / 'bin' / 'pip'} install" in err and "exited 3" in err, err
    assert not [c for c, _ in recorder.calls if c[-1] == "--help"], "no entry-point check after a failed pip"
