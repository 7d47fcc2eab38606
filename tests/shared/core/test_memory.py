"""The bus on the in-memory network: the same typed publish/subscribe, validation, counters and presence as on
Zenoh, delivered synchronously (no sleeps needed)."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator

import numpy as np
import pytest

from tests.harness.samples import rgb_frame
from vlacell.contracts.messages import Ping, encode, encoding_of
from vlacell.contracts.topics import CAMERA_DEVICE, DIAG_PING, DIAG_PONG, ROBOT_STATE, Delivery
from vlacell.core.bus import Bus, BusError, Publisher, Received
from vlacell.core.memory import MemoryNetwork
from vlacell.core.settings import BusSettings


def ping(pub: Publisher[Ping], n: int = 4) -> Ping:
    return Ping(header=pub.header(), sent_monotonic_ns=0, payload=np.arange(n, dtype=np.uint8), checksum=0)


@pytest.fixture
def network() -> MemoryNetwork:
    return MemoryNetwork()


@pytest.fixture
async def pair(network: MemoryNetwork) -> AsyncIterator[tuple[Bus, Bus]]:
    a = Bus(BusSettings(), cell="c", service="a", transport=network.transport())
    b = Bus(BusSettings(), cell="c", service="b", transport=network.transport())
    await a.open()
    await b.open()
    yield a, b
    await b.close()
    await a.close()


async def test_a_typed_message_arrives_once_put_returns(pair: tuple[Bus, Bus]) -> None:
    a, b = pair
    sub = b.subscribe(DIAG_PING)
    pub = a.publisher(DIAG_PING)
    assert pub.matching
    sent = ping(pub)
    pub.put(sent)
    got = sub.get_nowait()
    assert got is not None and got.key == "vlacell/c/diag/ping"
    assert got.message.header.source == "a" and np.array_equal(got.message.payload, sent.payload)
    assert sub.counters.received == 1 and pub._counters.sent == 1


async def test_matching_follows_subscribers(pair: tuple[Bus, Bus]) -> None:
    a, b = pair
    pub = a.publisher(DIAG_PONG)
    assert not pub.matching
    with pytest.raises(TimeoutError, match="no subscriber"):
        await pub.wait_matched(timeout_s=0.01)
    sub = b.subscribe(DIAG_PONG)
    await pub.wait_matched(timeout_s=0.01)
    sub.close()
    assert not pub.matching


async def test_templated_topics_match_every_instance(pair: tuple[Bus, Bus]) -> None:
    a, b = pair
    everything = b.subscribe(CAMERA_DEVICE, depth=8)  # no placeholder given: every camera
    only_top = b.subscribe(CAMERA_DEVICE, camera="top", depth=8)
    wrist = a.publisher(CAMERA_DEVICE, camera="wrist")
    top = a.publisher(CAMERA_DEVICE, camera="top")
    wrist.put(rgb_frame("wrist"))
    top.put(rgb_frame("top"))
    keys = [everything.get_nowait(), everything.get_nowait()]
    assert [k.key for k in keys if k] == ["vlacell/c/camera/device/wrist", "vlacell/c/camera/device/top"]
    first = only_top.get_nowait()
    assert first is not None and first.message.camera == "top" and only_top.get_nowait() is None


async def test_other_cells_hear_nothing_while_their_own_cell_does(network: MemoryNetwork) -> None:
    a = Bus(BusSettings(), cell="a", service="x", transport=network.transport())
    b = Bus(BusSettings(), cell="b", service="y", transport=network.transport())
    a2 = Bus(BusSettings(), cell="a", service="z", transport=network.transport())
    for bus in (a, b, a2):
        await bus.open()
    sub_b = b.subscribe(DIAG_PING)
    sub_a2 = a2.subscribe(DIAG_PING)  # positive control
    pub = a.publisher(DIAG_PING)
    pub.put(ping(pub))
    assert sub_a2.get_nowait() is not None
    assert sub_b.get_nowait() is None and sub_b.counters.received == 0
    await a2.wait_for_service("x", timeout_s=1)  # presence reaches cell a ...
    assert "x" not in b.alive()  # ... and never cell b
    for bus in (a, b, a2):
        await bus.close()


async def test_malformed_and_foreign_payloads_are_rejected_and_counted(pair: tuple[Bus, Bus]) -> None:
    a, b = pair
    sub = b.subscribe(DIAG_PING, depth=8)
    raw = a.raw_publisher("vlacell/c/diag/ping")
    raw.put(b"\x00garbage", encoding_of(Ping))
    raw.put(b"{}", "application/json")
    pub = a.publisher(DIAG_PING)
    pub.put(ping(pub))  # the next good message still arrives
    assert sub.counters.rejected == 2 and "not a vlacell payload" in sub.counters.last_rejection
    got = sub.get_nowait()
    assert got is not None and sub.get_nowait() is None


async def test_a_foreign_schema_on_a_topic_is_rejected(pair: tuple[Bus, Bus]) -> None:
    a, b = pair
    sub = b.subscribe(ROBOT_STATE)
    pub = a.publisher(DIAG_PING)
    raw = a.raw_publisher("vlacell/c/robot/state")
    raw.put(encode(ping(pub)), encoding_of(Ping))
    assert sub.counters.rejected == 1 and "carries vlacell.robot.RobotState" in sub.counters.last_rejection
    assert sub.get_nowait() is None


async def test_latest_wins_counts_superseded_apart_from_drops(pair: tuple[Bus, Bus]) -> None:
    a, b = pair
    latest = b.subscribe(DIAG_PING, delivery=Delivery.LATEST, depth=1)
    pub = a.publisher(DIAG_PING)
    for _ in range(5):
        pub.put(ping(pub))
    got = latest.get_nowait()
    assert got is not None and got.message.header.seq == 4, "only the newest is kept"
    assert latest.counters.superseded == 4 and latest.counters.dropped == 0
    assert latest.latest is not None and latest.latest.header.seq == 4


async def test_callback_subscriptions_run_in_the_publishers_thread(pair: tuple[Bus, Bus]) -> None:
    a, b = pair
    seen: list[Received[Ping]] = []
    sub = b.subscribe(DIAG_PING, callback=seen.append)
    pub = a.publisher(DIAG_PING)
    await asyncio.to_thread(pub.put, ping(pub))
    assert len(seen) == 1
    with pytest.raises(BusError, match="callback"):
        await sub.get()


async def test_presence_appears_and_vanishes(network: MemoryNetwork) -> None:
    watcher = Bus(BusSettings(), cell="c", service="watcher", transport=network.transport())
    await watcher.open()
    late = Bus(BusSettings(), cell="c", service="late", transport=network.transport())
    await late.open()
    await watcher.wait_for_service("late", timeout_s=1)
    assert watcher.alive()["late"] == {late.instance}
    await late.close()
    await watcher.wait_for_service("late", present=False, timeout_s=1)
    assert "late" not in watcher.alive()
    await watcher.close()


async def test_a_closed_bus_refuses_work(network: MemoryNetwork) -> None:
    bus = Bus(BusSettings(), cell="c", service="x", transport=network.transport())
    with pytest.raises(BusError, match="not open"):
        bus.publisher(DIAG_PING)
    await bus.open()
    assert bus.connected
    pub = bus.publisher(DIAG_PING)
    await bus.close()
    assert not bus.connected
    with pytest.raises(BusError, match="closed"):
        pub.put(ping(pub))


async def test_raw_publishers_stay_inside_the_cell(pair: tuple[Bus, Bus]) -> None:
    a, _ = pair
    for key in ("vlacell/other/diag/ping", "vlacell/c/**", "elsewhere/x"):
        with pytest.raises(ValueError, match="not a concrete key of cell"):
            a.raw_publisher(key)
    with pytest.raises(ValueError, match="outside cell"):
        a.subscribe_raw("vlacell/other/**")
