"""Shared fixtures: loopback endpoints, child processes that are always reaped, HTTP polling."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import importlib.util
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from vlacell.core.lifecycle import normal_scheduling
from vlacell.core.settings import BusSettings
from vlacell.tools.buscheck import free_tcp_port

REPO = Path(__file__).resolve().parents[1]

#: test modules that import torch or LeRobot at the top (every test in them is marked ``lerobot``)
LEROBOT_MODULES = frozenset(
    {
        Path("tests/services/policy/test_lerobot_runner.py"),
        Path("tests/services/policy/tiny_models.py"),
    }
)


def pytest_ignore_collect(collection_path: Path, config: pytest.Config) -> bool | None:
    """The fast lane (``-m "not lerobot"``) runs without the policy extra: modules that cannot even be imported
    without it are not collected there. Anywhere else a missing LeRobot is an error, not a skip."""
    if "not lerobot" not in (config.getoption("markexpr") or ""):
        return None
    if importlib.util.find_spec("lerobot") is not None:
        return None
    try:
        relative = collection_path.resolve().relative_to(REPO)
    except ValueError:
        return None
    return True if relative in LEROBOT_MODULES else None


#: a test that takes longer than this is named as it ends (so a CI log that is cut off still says where the
#: time went)
SLOW_TEST_S = 30.0


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    """Name each slow test, with its duration, on the terminal as soon as it ends."""
    if report.duration < SLOW_TEST_S:
        return
    terminal = _config.pluginmanager.get_plugin("terminalreporter") if _config is not None else None
    if terminal is not None:
        terminal.write_line(f"[slow test] {report.nodeid} ({report.when}): {report.duration:.0f} s")


_config: pytest.Config | None = None


@pytest.fixture(autouse=True)
def _normal_scheduling() -> None:
    """Every test starts on the normal scheduler: a real-time policy that Zenoh left on this thread would pass to
    every process the test starts (see :func:`vlacell.core.lifecycle.normal_scheduling`)."""
    normal_scheduling()


def pytest_configure(config: pytest.Config) -> None:
    global _config
    _config = config


@pytest.fixture
def endpoint() -> str:
    """A fresh TCP loopback endpoint for one test's Zenoh network."""
    return f"tcp/127.0.0.1:{free_tcp_port()}"


@pytest.fixture
def cell(request: pytest.FixtureRequest) -> str:
    """A cell name unique to the test, so concurrent tests never hear each other."""
    return "t" + str(abs(hash(request.node.nodeid)) % 10**8)


def listener(endpoint: str) -> BusSettings:
    """Bus settings that listen on ``endpoint`` with multicast scouting off."""
    return BusSettings(listen=(endpoint,), multicast_scouting=False)


def connector(endpoint: str) -> BusSettings:
    """Bus settings that connect to ``endpoint`` with multicast scouting off."""
    return BusSettings(connect=(endpoint,), multicast_scouting=False)


class Processes:
    """Starts child processes and guarantees they are gone when the test ends."""

    def __init__(self, tmp: Path) -> None:
        self._tmp = tmp
        self._procs: list[subprocess.Popen[bytes]] = []

    def start(self, *argv: str, name: str = "child") -> tuple[subprocess.Popen[bytes], Path]:
        """Start ``python argv...`` with stderr captured to a file; returns the process and that file."""
        log = self._tmp / f"{name}-{len(self._procs)}.log"
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        normal_scheduling()  # the child inherits this thread's policy
        with log.open("wb") as sink:
            proc = subprocess.Popen(
                [sys.executable, *argv],
                stdin=subprocess.DEVNULL,
                stdout=sink,
                stderr=subprocess.STDOUT,
                env=env,
                cwd=REPO,
            )
        self._procs.append(proc)
        return proc, log

    @property
    def started(self) -> list[subprocess.Popen[bytes]]:
        """Every process started so far, in start order."""
        return list(self._procs)

    def close(self) -> None:
        for proc in self._procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in self._procs:
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)


@pytest.fixture
def processes(tmp_path: Path) -> Iterator[Processes]:
    procs = Processes(tmp_path)
    try:
        yield procs
    finally:
        procs.close()


def wait_http(
    url: str,
    *,
    status: int = 200,
    timeout_s: float = 20.0,
    proc: subprocess.Popen[bytes] | None = None,
    log: Path | None = None,
) -> httpx.Response:
    """Poll ``url`` until it answers ``status``; fail with the child's log if it dies or time runs out."""
    deadline = time.monotonic() + timeout_s
    last: object = None
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            pytest.fail(f"process exited with {proc.returncode}:\n{log.read_text() if log else ''}")
        try:
            response = httpx.get(url, timeout=1.0)
            if response.status_code == status:
                return response
            last = response.status_code
        except httpx.TransportError as exc:
            last = exc
        time.sleep(0.05)
    pytest.fail(
        f"{url} did not answer {status} within {timeout_s} s (last: {last}):\n{log.read_text() if log else ''}"
    )
