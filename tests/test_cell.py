"""The cell so far, end to end: router + robot (twin) + camera (twin device streams) + policy (scripted expert),
each its own process on a routed Zenoh network; one episode started on the bus ends with the cube in the box.

The secure path by default: the router listens with mutual TLS and enforces the topic table's access control,
each service presents its own certificate, and the tester joins as the recorder (the identity that starts
episodes and may watch the whole cell). One episode also runs on the plain routed network."""

from __future__ import annotations

import asyncio
import signal
import time
import urllib.request
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.conftest import Processes, wait_http
from vlacell.contracts.messages import EpisodeEvent, EpisodeEventKind
from vlacell.contracts.topics import topic
from vlacell.core.bus import Bus
from vlacell.core.settings import BusSettings, ZenohMode
from vlacell.tools.buscheck import free_tcp_port
from vlacell.tools.security import init

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(240)]

TASK = "Pick up the green cube and put it in the blue box."


@dataclass
class RunningCell:
    """The cell's processes: a tester's bus session and each service's HTTP port."""

    bus: Bus
    ports: dict[str, int]


def robot_metric(port: int, name: str) -> float:
    """One counter from the robot's ``/metrics`` (Prometheus text)."""
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=5) as response:
        text = response.read().decode()
    for line in text.splitlines():
        if line.startswith((name + " ", name + "{")):
            return float(line.rsplit(" ", 1)[1])
    raise AssertionError(f"{name} not in the robot's metrics")


@dataclass(frozen=True)
class CellOptions:
    """How the test cell runs: extra policy arguments, and whether on the secure path."""

    policy_args: tuple[str, ...] = ()
    secure: bool = True


@pytest.fixture(scope="module")
def credentials(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The cell's CA, certificates and token (``vlacell security init``)."""
    directory = tmp_path_factory.mktemp("credentials")
    init(directory)
    return directory


@pytest.fixture
async def running_cell(
    cell: str, processes: Processes, request: pytest.FixtureRequest, credentials: Path
) -> AsyncIterator[RunningCell]:
    """The cell; ``request.param`` (indirect parametrisation) is its :class:`CellOptions`."""
    options: CellOptions = getattr(request, "param", CellOptions())
    policy_args = options.policy_args
    endpoint = f"{'tls' if options.secure else 'tcp'}/127.0.0.1:{free_tcp_port()}"
    secure = ["--bus.credentials", str(credentials)] if options.secure else []
    client = [
        "--cell",
        cell,
        "--bus.mode",
        "client",
        "--bus.connect",
        endpoint,
        "--no-bus.multicast-scouting",
        *secure,
    ]
    router_port = free_tcp_port()
    router, log = processes.start("-m", "vlacell.tools.cli", "router", "--cell", cell, "--bus.listen", endpoint,
                                  "--http-port", str(router_port), *secure, name="router")  # fmt: skip
    await asyncio.to_thread(wait_http, f"http://127.0.0.1:{router_port}/readyz", proc=router, log=log)
    ports = {name: free_tcp_port() for name in ("robot", "camera", "policy")}
    # The scripted expert plans for 0.15 m/s per unit of normalised action; the robot must scale alike.
    processes.start("-m", "vlacell.tools.cli", "robot", *client, "--http-port", str(ports["robot"]),
                    "--action-mapping.linear-scale-mps", "0.15", name="robot")  # fmt: skip
    processes.start("-m", "vlacell.tools.cli", "camera", *client, "--http-port", str(ports["camera"]),
                    "--config-file", "services/camera/vlacell/camera/examples/twin.yaml", name="camera")  # fmt: skip
    processes.start("-m", "vlacell.tools.cli", "policy", *client, "--http-port", str(ports["policy"]), *policy_args,
                    name="policy")  # fmt: skip
    settings = BusSettings(mode=ZenohMode.CLIENT, connect=(endpoint,), multicast_scouting=False,
                           credentials=credentials if options.secure else None)  # fmt: skip
    bus = Bus(settings, cell=cell, service="recorder" if options.secure else "tester")
    await bus.open()
    try:
        for name, port in ports.items():
            await asyncio.to_thread(wait_http, f"http://127.0.0.1:{port}/healthz", timeout_s=90)
            await bus.wait_for_service(name, timeout_s=30)
        assert router.poll() is None, log.read_text()
        yield RunningCell(bus, ports)
    finally:
        await bus.close()


async def run_episode(cell_bus: Bus) -> int:
    """Start an episode on the bus, wait for the cube in the box, stop it; returns the chunks seen."""
    status_sub = cell_bus.subscribe(topic("sim.task"))
    chunks = cell_bus.subscribe(topic("policy.actions"), depth=512)
    frames = cell_bus.subscribe(topic("camera.frames"))
    deadline = time.monotonic() + 30
    while not (fs := (await asyncio.wait_for(frames.get(), 10)).message).complete:
        assert time.monotonic() < deadline, f"no complete frame set yet: {fs.missing}"
    assert {f.camera for f in fs.frames} == {"top", "side", "wrist"}
    events = cell_bus.publisher(topic("episode.events"))
    await events.wait_matched(timeout_s=10)  # the robot's and the policy's subscriptions reached this process
    events.put(
        EpisodeEvent(header=events.header(), episode_id="ep-1", kind=EpisodeEventKind.STARTED, task=TASK)
    )
    grasped, n_chunks, start = False, 0, time.monotonic()
    while time.monotonic() - start < 90:
        status = (await asyncio.wait_for(status_sub.get(), 10)).message
        while chunks.get_nowait() is not None:
            n_chunks += 1
        grasped |= status.grasped.get("green", False)
        if status.in_box.get("green"):
            break
    else:
        pytest.fail(f"the cube never reached the box (grasped: {grasped}, chunks: {n_chunks})")
    assert grasped and n_chunks > 5
    events.put(EpisodeEvent(header=events.header(), episode_id="ep-1", kind=EpisodeEventKind.STOPPED))
    return n_chunks


@pytest.mark.parametrize(
    "running_cell",
    [CellOptions(secure=True), CellOptions(secure=False)],
    indirect=True,
    ids=["secure", "plain"],
)
async def test_one_episode_puts_the_cube_in_the_box(running_cell: RunningCell) -> None:
    await run_episode(running_cell.bus)


#: 250 ms extra per inference, 30-step chunks (1 s at 30 Hz): the next chunk is asked for with 0.5 s left
SLOW_POLICY = ("--added-latency-ms", "250", "--runner", '{"type": "scripted", "chunk_size": 30}')


@pytest.mark.parametrize("running_cell", [CellOptions(SLOW_POLICY)], indirect=True, ids=["slow-policy"])
async def test_a_slow_policy_keeps_the_robot_queue_non_empty(running_cell: RunningCell) -> None:
    """Inference slower than a control period but faster than the chunk: the robot never runs dry."""
    port = running_cell.ports["robot"]
    await run_episode(running_cell.bus)
    chunk_ticks = await asyncio.to_thread(robot_metric, port, "vlacell_robot_chunk_ticks_total")
    starved = await asyncio.to_thread(robot_metric, port, "vlacell_robot_starved_ticks_total")
    assert chunk_ticks > 500  # > 4 s of policy control at 125 Hz
    # The first chunk arrives with its oldest steps already past; after that the queue must never run dry.
    assert starved / chunk_ticks < 0.02, f"{starved:.0f} of {chunk_ticks:.0f} chunk-mode ticks starved"


async def test_sigint_stops_every_process_cleanly(running_cell: RunningCell, processes: Processes) -> None:
    children = processes.started
    for proc in reversed(children):
        proc.send_signal(signal.SIGINT)
    codes = [await asyncio.to_thread(proc.wait, 5) for proc in children]
    assert codes == [0] * len(children)
