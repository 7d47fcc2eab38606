"""A recorder killed with SIGKILL mid-episode: on restart its file is recovered to within 1 s of the kill."""

from __future__ import annotations

import asyncio
import signal
import time
from pathlib import Path

import httpx
import pytest

from tests.conftest import Processes, connector, wait_http
from vlacell.contracts.messages import ControlMode, RobotState
from vlacell.contracts.topics import TOPICS, topic
from vlacell.core.bus import Bus
from vlacell.mcap.reader import is_complete, open_episode
from vlacell.tools.buscheck import free_tcp_port

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]


def recorder_args(cell: str, endpoint: str, port: int, directory: Path) -> list[str]:
    return ["-m", "vlacell.tools.cli", "recorder", "--cell", cell, "--bus.listen", endpoint,
            "--no-bus.multicast-scouting", "--http-port", str(port), "--recordings-dir", str(directory),
            "--flush-interval-ms", "500"]  # fmt: skip


def state(pub: object, i: int) -> RobotState:
    header = pub.header()  # type: ignore[attr-defined]
    zeros = (0.0, 0.0, 0.0)
    return RobotState(header=header, joint_positions_rad=(0.0,) * 6, joint_velocities_radps=(0.0,) * 6,
                      tcp_position_m=(0.4, 0.0, 0.3), tcp_orientation_xyzw=(0.0, 1.0, 0.0, 0.0),
                      tcp_linear_mps=zeros, tcp_angular_radps=zeros, gripper_position_m=0.02, mode=ControlMode.HOLD,
                      applied_linear_mps=zeros, applied_angular_radps=zeros)  # fmt: skip


async def test_sigkill_mid_episode_loses_at_most_a_second(
    endpoint: str, cell: str, processes: Processes, tmp_path: Path
) -> None:
    directory = tmp_path / "rec"
    port = free_tcp_port()
    proc, log = processes.start(*recorder_args(cell, endpoint, port, directory), name="recorder")
    await asyncio.to_thread(wait_http, f"http://127.0.0.1:{port}/readyz", proc=proc, log=log, timeout_s=30)
    bus = Bus(connector(endpoint), cell=cell, service="tester")
    await bus.open()
    try:
        await bus.wait_for_service("recorder", timeout_s=10)
        pub = bus.publisher(topic("robot.state"))
        await asyncio.sleep(0.3)
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}") as client:
            episode = (await client.post("/episodes", json={"task": "crash test"})).json()
        for i in range(250):  # 2 s at 125 Hz
            pub.put(state(pub, i))
            await asyncio.sleep(0.008)
        await asyncio.sleep(0.05)
        killed_ns = time.time_ns()
        proc.send_signal(signal.SIGKILL)
        proc.wait(5)
    finally:
        await bus.close()
    path = directory / f"{episode['id']}.mcap"
    assert not is_complete(path)  # unfinished: no summary, no footer

    proc2, log2 = processes.start(*recorder_args(cell, endpoint, port, directory), name="recorder-again")
    await asyncio.to_thread(wait_http, f"http://127.0.0.1:{port}/readyz", proc=proc2, log=log2, timeout_s=30)
    async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}") as client:
        info = (await client.get(f"/episodes/{episode['id']}")).json()
    assert info["status"] == "crashed" and info["outcome"] == "crashed"
    assert "recovered" in info["notes"]
    assert is_complete(path)
    recovered = open_episode(path)
    assert not recovered.truncated
    key = TOPICS["robot.state"].key(cell)
    times = [r.log_time_ns for r in recovered.iter_messages(keys=[key])]
    assert len(times) > 100
    assert killed_ns - times[-1] < 1_000_000_000, f"lost {(killed_ns - times[-1]) / 1e9:.2f} s"
    assert recovered.metadata["vlacell.outcome"]["outcome"] == "crashed"
    proc2.send_signal(signal.SIGINT)
    assert proc2.wait(10) == 0
