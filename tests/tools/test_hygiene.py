"""Process hygiene and liveness across the whole cell: a vanished recorder stops the episode, a crashed camera
under ``vlacell up`` comes back, and ``vlacell demo`` leaves no process behind however it is stopped."""

from __future__ import annotations

import asyncio
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from tests.harness.paths import REPO
from vlacell.contracts.messages import ControlMode
from vlacell.contracts.topics import ROBOT_STATE, SIM_TASK
from vlacell.core.bus import Bus
from vlacell.core.settings import BusSettings
from vlacell.tools.launch import Cell, CellPlan

pytestmark = [pytest.mark.integration, pytest.mark.slow]

TASK = "Pick up the green cube and put it in the blue box."


def processes_with(marker: str) -> list[str]:
    """Command lines of live processes that contain ``marker`` (``--cell NAME``, or a unique path) followed by a
    space or the end of the line. Whole command lines (``-ww``): ps cuts them at 80 columns otherwise, and a
    checkout in a longer path then hides the cell name."""
    out = subprocess.run(["ps", "-ww", "-eo", "pid,args"], capture_output=True, text=True, check=True).stdout
    pattern = re.compile(re.escape(marker.rstrip()) + r"(\s|$)")
    return [line for line in out.splitlines()[1:] if pattern.search(line) and "ps -ww" not in line]


def start_logged(log: Path, *argv: str) -> subprocess.Popen[bytes]:
    """``vlacell argv...`` as a child process, its output into ``log``."""
    with log.open("wb") as sink:
        return subprocess.Popen([sys.executable, "-m", "vlacell.tools.cli", *argv], cwd=REPO, stdout=sink,
                                stderr=subprocess.STDOUT)  # fmt: skip


def wait_gone(marker: str, timeout_s: float) -> list[str]:
    deadline = time.monotonic() + timeout_s
    while (left := processes_with(marker)) and time.monotonic() < deadline:
        time.sleep(0.2)
    return left


@pytest.mark.timeout(300)
async def test_a_recorder_killed_mid_episode_stops_the_episode_and_the_arm_holds(
    tmp_path: Path, cell: str
) -> None:
    plan = CellPlan(cell=cell, http_ports={}, log_dir=tmp_path / "logs", recordings_dir=tmp_path / "rec",
                    log_level="WARNING")  # fmt: skip
    launched = Cell(plan)
    try:
        await asyncio.to_thread(launched.start)
        await asyncio.to_thread(launched.wait_ready, 120)
        bus = Bus(launched.bus_settings(), cell=cell, service="tester")
        await bus.open()
        try:
            states = bus.subscribe(ROBOT_STATE)
            recorder = launched.launched["recorder"]
            async with httpx.AsyncClient(base_url=recorder.url, timeout=30) as client:
                episode = (await client.post("/episodes", json={"task": TASK})).json()
            deadline = time.monotonic() + 30
            while (await asyncio.wait_for(states.get(), 5)).message.mode is not ControlMode.CHUNK:
                assert time.monotonic() < deadline, "the policy never took over"
            await asyncio.sleep(1.0)  # moving
            t0 = time.perf_counter()
            recorder.proc.kill()  # SIGKILL: nothing in the recorder runs again
            while (await asyncio.wait_for(states.get(), 5)).message.mode is ControlMode.CHUNK:
                assert time.perf_counter() - t0 < 5.0, "the arm kept running a dead recorder's episode"
            held_ms = (time.perf_counter() - t0) * 1000
            sys.stderr.write(f"recorder SIGKILL -> the arm holds: {held_ms:.0f} ms\n")
            assert held_ms < 1000, f"the arm held only after {held_ms:.0f} ms"
            async with httpx.AsyncClient(timeout=10) as client:
                info = (await client.get(f"{launched.launched['policy'].url}/info")).json()
            assert info["episode"]["id"] is None and not info["episode"]["inference_enabled"]
            # the restarted recorder reports the episode crashed, its file readable
            relaunched = launched.relaunch("recorder")
            await asyncio.to_thread(launched.wait_ready, 60)
            async with httpx.AsyncClient(timeout=10) as client:
                listed = (await client.get(f"{relaunched.url}/episodes/{episode['id']}")).json()
            assert listed["status"] == "crashed" and listed["outcome"] == "crashed"
        finally:
            await bus.close()
    finally:
        await asyncio.to_thread(launched.stop)


@pytest.mark.timeout(400)
async def test_a_crashed_camera_under_up_comes_back_and_the_episode_goes_on(
    tmp_path: Path, cell: str
) -> None:
    log = tmp_path / "up.log"
    up = start_logged(log, "up", "--cell", cell, "--free-ports", "--recordings-dir", str(tmp_path / "rec"),
                      "--log-dir", str(tmp_path / "logs"))  # fmt: skip
    try:
        deadline = time.monotonic() + 180
        while "is up:" not in log.read_text(errors="replace"):
            assert up.poll() is None and time.monotonic() < deadline, log.read_text(errors="replace")
            await asyncio.sleep(0.5)
        text = log.read_text()
        urls = {line.split()[0]: line.split()[1] for line in text.splitlines() if line.startswith("  ")}
        buses = tuple(line.split("(bus ")[1].rstrip(")") for line in text.splitlines() if "(bus " in line)
        bus = Bus(BusSettings(connect=buses, multicast_scouting=False), cell=cell, service="tester")
        await bus.open()
        try:
            task = bus.subscribe(SIM_TASK)
            async with httpx.AsyncClient(base_url=urls["recorder"], timeout=30) as client:
                episode = (await client.post("/episodes", json={"task": TASK})).json()
            await asyncio.sleep(2.0)
            camera_pid = next(int(line.split()[0]) for line in processes_with(f"--cell {cell} ")
                              if " camera " in line)  # fmt: skip
            os.kill(camera_pid, signal.SIGKILL)
            deadline = time.monotonic() + 120
            while "restarting it in" not in log.read_text(errors="replace"):
                assert time.monotonic() < deadline, log.read_text(errors="replace")
                await asyncio.sleep(0.2)
            placed = False
            while not placed and time.monotonic() < deadline:
                placed = bool((await asyncio.wait_for(task.get(), 10)).message.in_box.get("green"))
            assert placed, "the episode did not go on after the camera came back"
            async with httpx.AsyncClient(base_url=urls["recorder"], timeout=30) as client:
                done = (
                    await client.post(f"/episodes/{episode['id']}/stop", json={"outcome": "success"})
                ).json()
            assert done["status"] == "finished"
            assert any(line for line in processes_with(f"--cell {cell} ") if " camera " in line), (
                "it came back"
            )
        finally:
            await bus.close()
    finally:
        up.send_signal(signal.SIGTERM)
        assert up.wait(30) == 0 or "restart" in log.read_text()
    assert wait_gone(f"--cell {cell} ", 10) == []


@pytest.mark.timeout(300)
@pytest.mark.parametrize("how", ["SIGTERM", "SIGKILL", "SIGHUP"])
def test_demo_leaves_no_process_behind(tmp_path: Path, cell: str, how: str) -> None:
    out = tmp_path / "demo"
    log = tmp_path / "demo.log"
    demo = start_logged(log, "demo", "--cell", cell, "--episodes", "3", "--no-export", "--out", str(out))
    deadline = time.monotonic() + 180
    while "episode 1:" not in log.read_text(errors="replace"):
        assert demo.poll() is None and time.monotonic() < deadline, log.read_text(errors="replace")
        time.sleep(0.3)
    running = processes_with(f"--cell {cell}")
    services = {svc for svc in ("demo", "camera", "policy", "recorder", "robot") for line in running
                if f"vlacell.tools.cli {svc} " in line}  # fmt: skip
    assert services == {"demo", "camera", "policy", "recorder", "robot"}, ("the positive control", running)
    demo.send_signal(getattr(signal, how))
    code = demo.wait(30)
    assert code in (130, -signal.SIGKILL), (code, log.read_text(errors="replace")[-2000:])
    left = wait_gone(f"--cell {cell} ", 10)
    assert left == [], f"{how} left these behind: {left}"
    if how != "SIGKILL":  # stopped gracefully: every service logged its own orderly stop
        for name in ("robot", "camera", "policy", "recorder"):
            assert "service stopped" in (out / "logs" / f"{name}.log").read_text(errors="replace"), name
