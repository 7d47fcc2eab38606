"""Two cells on one Zenoh network stay apart: a router process, a robot twin in cell A and one in cell B, each
its own process, every session a client of the router. Twist commands published in cell A move robot A;
robot B receives none of them and stays still, and a subscriber in cell B sees nothing of cell A."""

from __future__ import annotations

import asyncio
import contextlib
import re
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass

import httpx
import numpy as np
import pytest

from tests.conftest import Processes, wait_http
from vlacell.contracts.messages import ControlMode, RobotState, TwistCommand
from vlacell.contracts.topics import Delivery, cell_pattern, topic
from vlacell.core.bus import Bus, Subscription
from vlacell.core.settings import BusSettings, ZenohMode
from vlacell.tools.buscheck import free_tcp_port

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(60)]


@dataclass
class Robot:
    cell: str
    url: str
    bus: Bus
    state: Subscription[RobotState]

    async def latest(self) -> RobotState:
        while self.state.get_nowait() is not None:
            pass
        return (await asyncio.wait_for(self.state.get(), 5)).message

    def twists_received(self) -> float:
        """The robot's own count of twist commands received, from its /metrics."""
        text = httpx.get(f"{self.url}/metrics", timeout=5).text
        pattern = (
            r'vlacell_bus_messages_total\{[^}]*direction="received"[^}]*topic="robot\.twist"[^}]*\} (\S+)'
        )
        match = re.search(pattern, text)
        assert match, text[:2000]
        return float(match.group(1))


@pytest.fixture
async def two_cells(endpoint: str, cell: str, processes: Processes) -> AsyncIterator[tuple[Robot, Robot]]:
    cells = (f"{cell}a", f"{cell}b")
    router_port = free_tcp_port()
    router, log = processes.start("-m", "vlacell.tools.cli", "router", "--bus.listen", endpoint,
                                  "--http-port", str(router_port), name="router")  # fmt: skip
    await asyncio.to_thread(wait_http, f"http://127.0.0.1:{router_port}/readyz", proc=router, log=log)
    ports = [free_tcp_port() for _ in cells]

    def robot_argv(name: str, port: int) -> list[str]:
        return ["-m", "vlacell.tools.cli", "robot", "--cell", name, "--bus.mode", "client", "--bus.connect", endpoint,
                "--no-bus.multicast-scouting", "--http-port", str(port), "--no-publish-cameras",
                "--authority", "teleop", "--log-level", "WARNING"]  # fmt: skip

    started = [
        processes.start(*robot_argv(n, p), name=f"robot-{n}") for n, p in zip(cells, ports, strict=True)
    ]
    robots: list[Robot] = []
    try:
        for name, port, (proc, plog) in zip(cells, ports, started, strict=True):
            url = f"http://127.0.0.1:{port}"
            await asyncio.to_thread(wait_http, f"{url}/readyz", proc=proc, log=plog, timeout_s=30)
            settings = BusSettings(mode=ZenohMode.CLIENT, connect=(endpoint,), multicast_scouting=False)
            bus = Bus(settings, cell=name, service="tester")
            await bus.open()
            robots.append(Robot(name, url, bus, bus.subscribe(topic("robot.state"), depth=4)))
            await bus.wait_for_service("robot", timeout_s=10)
            assert bus.alive()["robot"], name
            await asyncio.wait_for(robots[-1].state.get(), 10)
        yield robots[0], robots[1]
    finally:
        for robot in robots:
            await robot.bus.close()


async def test_commands_in_one_cell_never_reach_the_other(two_cells: tuple[Robot, Robot]) -> None:
    a, b = two_cells
    # cell B, as seen from inside cell B: every key and the command topic itself
    b_everything = b.bus.subscribe_raw(cell_pattern(b.cell), depth=64, delivery=Delivery.LATEST)
    b_twists = b.bus.subscribe(topic("robot.twist"))
    b_keys: set[str] = set()

    async def watch() -> None:
        while True:
            b_keys.add((await b_everything.get()).key)

    watcher = asyncio.create_task(watch())
    a_start, b_start = await a.latest(), await b.latest()
    assert b_start.mode in (ControlMode.IDLE, ControlMode.HOLD)
    twist = a.bus.publisher(topic("robot.twist"))
    await twist.wait_matched(timeout_s=10)  # cell A's robot subscribes (B's subscriptions are another cell's)
    end = time.monotonic() + 1.0
    sent, a_twisting = 0, 0
    while time.monotonic() < end:
        twist.put(
            TwistCommand(header=twist.header(), linear_mps=(0.05, 0.0, 0.0), angular_radps=(0.0, 0.0, 0.0))
        )
        sent += 1
        await asyncio.sleep(1 / 30)
        while (received := a.state.get_nowait()) is not None:
            state = received.message
            a_twisting += state.mode is ControlMode.TWIST and state.applied_linear_mps[0] > 0.04
    a_end, b_after = await a.latest(), await b.latest()
    watcher.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await watcher

    # robot A obeyed (distances on the twin's clock, which a loaded machine slows down: generous bounds)
    assert a_twisting > 0, "robot A never tracked the twist"
    assert a_end.tcp_position_m[0] - a_start.tcp_position_m[0] > 0.005
    assert np.abs(np.subtract(a_end.joint_positions_rad, a_start.joint_positions_rad)).max() > 2e-3
    assert await asyncio.to_thread(a.twists_received) >= sent * 0.9
    # robot B heard nothing and did not move
    assert await asyncio.to_thread(b.twists_received) == 0
    assert b_after.mode is b_start.mode and b_after.applied_linear_mps == (0.0, 0.0, 0.0)
    assert np.abs(np.subtract(b_after.joint_positions_rad, b_start.joint_positions_rad)).max() < 1e-3
    assert np.linalg.norm(np.subtract(b_after.tcp_position_m, b_start.tcp_position_m)) < 1e-3
    # and a subscriber of cell B saw only cell B: its robot's own streams, no command, nothing of cell A
    assert b_twists.get_nowait() is None
    assert b_keys and all(k.startswith(f"vlacell/{b.cell}/") for k in b_keys), b_keys
    assert not [k for k in b_keys if "/command/" in k], b_keys
    assert f"vlacell/{b.cell}/robot/state" in b_keys
    # presence is per cell too: each tester sees exactly one robot
    assert len(a.bus.alive()["robot"]) == 1 and len(b.bus.alive()["robot"]) == 1
    assert a.bus.alive()["robot"] != b.bus.alive()["robot"]
