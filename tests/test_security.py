"""The secure cell against hostile peers: real Zenoh sessions on loopback, a router with mutual TLS and the access
control generated from the topic table (what ``vlacell router --bus.credentials DIR`` runs), clients presenting
the certificates ``vlacell security init`` made.

Every "never arrives" is checked after a positive control on the same link and subscriber: something the table
allows arrived first (and the same forgery goes through a router without access control)."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import pytest
import zenoh

from tests.harness.samples import samples
from vlacell.contracts.messages import Message
from vlacell.contracts.topics import (
    EPISODE_EVENTS,
    POLICY_ACTIONS,
    POLICY_OBSERVATIONS,
    ROBOT_ESTOP,
    ROBOT_GRIPPER,
    ROBOT_JOINT,
    ROBOT_POSE,
    ROBOT_STATE,
    ROBOT_TWIST,
    Topic,
    cell_pattern,
)
from vlacell.core.bus import Bus, BusError, Received
from vlacell.core.settings import BusSettings, ZenohMode
from vlacell.tools import pki
from vlacell.tools.buscheck import free_tcp_port
from vlacell.tools.security import CA_KEY_FILE, init

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

#: long enough for a message on loopback to have arrived many times over (they take about a millisecond)
SETTLE_S = 0.5
#: what the camera must never get to the robot (e-stop excepted: anyone may stop the arm)
ROBOT_COMMANDS: tuple[Topic[Any], ...] = (ROBOT_TWIST, ROBOT_POSE, ROBOT_JOINT, ROBOT_GRIPPER)


@pytest.fixture(scope="module")
def credentials(tmp_path_factory: pytest.TempPathFactory) -> Path:
    directory = tmp_path_factory.mktemp("credentials")
    init(directory)
    # an identity the CA signed but the topic table does not know
    ca = pki.load(directory / "ca.pem", directory / CA_KEY_FILE)
    intruder = pki.issue(ca, "intruder")
    pki.write_public(directory / "intruder.pem", intruder.cert_pem())
    pki.write_private(directory / "intruder.key", intruder.key_pem())
    return directory


@pytest.fixture(scope="module")
def foreign_credentials(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A complete set from another cell's CA."""
    directory = tmp_path_factory.mktemp("foreign")
    init(directory)
    return directory


def sample(t: Topic[Any], bus: Bus) -> Message:
    """A valid message of ``t``'s type with a header from ``bus`` (its source is the bus's identity)."""
    message = samples()[t.message.SCHEMA]
    return message.model_copy(update={"header": bus.publisher(t).header()})


class Router:
    """A router session of ``cell`` on a fresh TLS loopback port (with or without the access control)."""

    def __init__(self, credentials: Path, cell: str, *, acl: bool = True) -> None:
        self.endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
        settings = BusSettings(mode=ZenohMode.ROUTER, listen=(self.endpoint,), credentials=credentials)
        self.session: Any = zenoh.open(settings.zenoh_config(identity="router", cell=cell if acl else None))

    def close(self) -> None:
        self.session.close()


@pytest.fixture
def router_factory(credentials: Path, cell: str) -> Any:
    routers: list[Router] = []

    def make(*, acl: bool = True) -> Router:
        router = Router(credentials, cell, acl=acl)
        routers.append(router)
        return router

    yield make
    for router in routers:
        router.close()


@pytest.fixture
async def join(credentials: Path, cell: str) -> AsyncIterator[Callable[..., Any]]:
    buses: list[Bus] = []

    async def make(identity: str, router: Router, directory: Path | None = None) -> Bus:
        settings = BusSettings(
            mode=ZenohMode.CLIENT, connect=(router.endpoint,), credentials=directory or credentials
        )
        bus = Bus(settings, cell=cell, service=identity)
        await bus.open()
        buses.append(bus)
        return bus

    yield make
    for bus in buses:
        await bus.close()


class Inbox:
    """Everything a bus receives on some topics, by topic name, with the header source of each. The callbacks
    run on Zenoh's delivery thread; they hand the arrival to the test's event loop."""

    def __init__(self, bus: Bus, topics: tuple[Topic[Any], ...]) -> None:
        self._loop = asyncio.get_running_loop()
        self.got: dict[str, list[str]] = {t.name: [] for t in topics}
        self._arrived = {t.name: asyncio.Event() for t in topics}
        for t in topics:
            bus.subscribe(t, depth=256, callback=self._on(t.name))

    def _on(self, name: str) -> Callable[[Received[Any]], None]:
        def arrived(received: Received[Any]) -> None:
            self.got[name].append(received.message.header.source)
            self._loop.call_soon_threadsafe(self._arrived[name].set)

        return arrived

    async def wait_for(self, name: str, timeout_s: float = 10.0) -> None:
        await asyncio.wait_for(self._arrived[name].wait(), timeout_s)


async def publish(bus: Bus, t: Topic[Any], times: int = 3) -> None:
    pub = bus.publisher(t)
    for _ in range(times):
        pub.put(sample(t, bus))
        await asyncio.sleep(0.01)


async def test_a_peer_without_a_certificate_or_with_another_ca_s_cannot_connect(
    router_factory: Any, join: Any, credentials: Path, foreign_credentials: Path
) -> None:
    router = router_factory()
    assert (await join("camera", router)).connected, "positive control: the cell's own certificate connects"
    no_cert = zenoh.Config()
    for key, value in {"mode": '"client"', "connect/endpoints": f'["{router.endpoint}"]',
                       "scouting/multicast/enabled": "false",
                       "transport/link/tls/root_ca_certificate": f'"{credentials / "ca.pem"}"'}.items():  # fmt: skip
        no_cert.insert_json5(key, value)
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(no_cert)
    with pytest.raises(BusError, match="Unable to connect"):
        await join("camera", router, foreign_credentials)


async def test_the_camera_cannot_command_the_robot_nor_forge_episodes_or_chunks(
    router_factory: Any, join: Any
) -> None:
    router = router_factory()
    robot = await join("robot", router)
    inbox = Inbox(robot, (*ROBOT_COMMANDS, ROBOT_ESTOP, POLICY_ACTIONS, EPISODE_EVENTS))
    camera = await join("camera", router)
    for t in (*ROBOT_COMMANDS, POLICY_ACTIONS, EPISODE_EVENTS):
        await publish(camera, t)
    await publish(camera, ROBOT_ESTOP, times=1)  # anyone may stop the arm: the link and the robot work
    await inbox.wait_for(ROBOT_ESTOP.name)
    # the identities the table names do get through to the same subscriptions
    await publish(await join("console", router), ROBOT_TWIST)
    await publish(await join("teleop", router), ROBOT_POSE)
    await publish(await join("policy", router), POLICY_ACTIONS)
    await publish(await join("recorder", router), EPISODE_EVENTS)
    for t in (ROBOT_TWIST, ROBOT_POSE, POLICY_ACTIONS, EPISODE_EVENTS):
        await inbox.wait_for(t.name)
    await asyncio.sleep(SETTLE_S)
    assert inbox.got[ROBOT_ESTOP.name] == ["camera"]
    for t in (*ROBOT_COMMANDS, POLICY_ACTIONS, EPISODE_EVENTS):
        assert "camera" not in inbox.got[t.name], f"the camera's {t.name} reached the robot"
    assert inbox.got[ROBOT_TWIST.name] and set(inbox.got[ROBOT_TWIST.name]) == {"console"}


async def test_without_the_access_control_the_same_forgery_reaches_the_robot(
    router_factory: Any, join: Any
) -> None:
    """The negative control of the test above: what stops the camera is the router's access control."""
    router = router_factory(acl=False)
    robot = await join("robot", router)
    inbox = Inbox(robot, (ROBOT_TWIST, POLICY_ACTIONS))
    camera = await join("camera", router)
    await publish(camera, ROBOT_TWIST)
    await publish(camera, POLICY_ACTIONS)
    await inbox.wait_for(ROBOT_TWIST.name)
    await inbox.wait_for(POLICY_ACTIONS.name)


async def test_the_policy_can_publish_chunks_but_not_robot_state(router_factory: Any, join: Any) -> None:
    router = router_factory()
    robot = await join("robot", router)
    chunks = Inbox(robot, (POLICY_ACTIONS,))
    console = await join("console", router)
    states = Inbox(console, (ROBOT_STATE,))
    policy = await join("policy", router)
    await publish(policy, ROBOT_STATE, times=5)  # a spoofed state first ...
    await publish(policy, POLICY_ACTIONS)
    await chunks.wait_for(POLICY_ACTIONS.name)
    assert set(chunks.got[POLICY_ACTIONS.name]) == {"policy"}
    await publish(robot, ROBOT_STATE)  # ... then the robot's own
    await states.wait_for(ROBOT_STATE.name)
    await asyncio.sleep(SETTLE_S)
    assert set(states.got[ROBOT_STATE.name]) == {"robot"}, "the policy's forged robot state was delivered"


async def test_an_identity_the_table_does_not_know_gets_and_sends_nothing(
    router_factory: Any, join: Any
) -> None:
    router = router_factory()
    robot = await join("robot", router)
    commands = Inbox(robot, (ROBOT_ESTOP,))
    intruder = await join("intruder", router)  # signed by the cell's CA: it connects
    watched = Inbox(intruder, (ROBOT_STATE,))
    console = await join("console", router)
    seen = Inbox(console, (ROBOT_STATE,))
    await publish(intruder, ROBOT_ESTOP)
    await publish(robot, ROBOT_STATE)
    await seen.wait_for(ROBOT_STATE.name)  # positive control: the state was published and routed
    await publish(console, ROBOT_ESTOP, times=1)
    await commands.wait_for(ROBOT_ESTOP.name)
    await asyncio.sleep(SETTLE_S)
    assert watched.got[ROBOT_STATE.name] == [], "the intruder read the robot's state"
    assert commands.got[ROBOT_ESTOP.name] == ["console"], "an unknown identity reached the robot"


async def test_the_recorder_receives_the_whole_cell(router_factory: Any, join: Any, cell: str) -> None:
    """Its subscription is ``vlacell/<cell>/**``: every publisher must learn of it (no narrower rule would let
    that declaration through), or a topic nobody else subscribes to (the policy's observations) goes
    unrecorded."""
    router = router_factory()
    recorder = await join("recorder", router)
    keys: set[str] = set()
    recorder.subscribe_raw(cell_pattern(cell), callback=lambda sample: keys.add(sample.key))
    policy = await join("policy", router)
    robot = await join("robot", router)
    wanted = {POLICY_OBSERVATIONS.key(cell), ROBOT_STATE.key(cell)}
    async with asyncio.timeout(10):
        while not wanted <= keys:
            await publish(policy, POLICY_OBSERVATIONS, times=1)
            await publish(robot, ROBOT_STATE, times=1)
            await asyncio.sleep(0.05)
