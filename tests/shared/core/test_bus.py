"""The bus across processes: real Zenoh sessions on TCP loopback, multicast scouting off.

The test process opens a listening bus; peers (the real echo service, a relay test service) run in
separate processes and connect to it.
"""

from __future__ import annotations

import asyncio
import json
import re
import time
import zlib
from collections.abc import AsyncIterator
from typing import Any

import httpx
import numpy as np
import pytest
import zenoh

from tests.conftest import Processes, connector, listener, wait_http
from vlacell.contracts.messages import (
    ActionChunk,
    CameraFrame,
    FrameSet,
    Observation,
    Ping,
    PixelFormat,
    encode,
    encoding_of,
)
from vlacell.contracts.topics import topic
from vlacell.core.bus import Bus, _wait_until
from vlacell.tools.buscheck import free_tcp_port

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]


@pytest.fixture
async def bus(endpoint: str, cell: str) -> AsyncIterator[Bus]:
    bus = Bus(listener(endpoint), cell=cell, service="tester")
    await bus.open()
    yield bus
    await bus.close()


def frame_set(header: Any, rng: np.random.Generator, size: int = 256) -> FrameSet:
    frames = tuple(
        CameraFrame(
            header=header,
            camera=f"camera{i + 1}",
            width_px=size,
            height_px=size,
            pixel_format=PixelFormat.RGB8,
            pixels=rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
        )
        for i in range(3)
    )
    return FrameSet(header=header, frames=frames, complete=True)


def start_relay(processes: Processes, endpoint: str, cell: str, delay_ms: int = 0) -> tuple[str, Any, Any]:
    port = free_tcp_port()
    proc, log = processes.start(
        "-m", "tests.shared.core.relay_service", "--cell", cell, "--bus.connect", endpoint,
        "--no-bus.multicast-scouting", "--http-port", str(port), "--delay-ms", str(delay_ms),
        name="relay",
    )  # fmt: skip
    url = f"http://127.0.0.1:{port}"
    wait_http(f"{url}/readyz", proc=proc, log=log)
    return url, proc, log


async def publish_until_relayed(bus: Bus, fs_factory: Any, timeout_s: float = 10.0) -> None:
    """Zenoh routes a new subscriber asynchronously: publish until the first relay comes back."""
    pub = bus.publisher(topic("camera.frames"))
    out = bus.subscribe(topic("policy.observations"))
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        pub.put(fs_factory(pub.header()))
        try:
            await asyncio.wait_for(out.get(), 0.3)
            break
        except TimeoutError:
            continue
    else:
        pytest.fail("relay never answered")
    while out.get_nowait() is not None:
        pass
    pub.close()
    out.close()


def metric(text: str, name: str, topic_name: str) -> float:
    match = re.search(rf'^{name}\{{[^}}]*topic="{re.escape(topic_name)}"[^}}]*\}} (\S+)$', text, re.MULTILINE)
    assert match, f"{name} for {topic_name} not in /metrics:\n{text}"
    return float(match.group(1))


async def test_small_message_round_trip_through_echo_process(
    bus: Bus, endpoint: str, cell: str, processes: Processes
) -> None:
    port = free_tcp_port()
    proc, log = processes.start(
        "-m", "vlacell.tools.cli", "echo", "--cell", cell, "--bus.connect", endpoint, "--no-bus.multicast-scouting",
        "--http-port", str(port), name="echo",
    )  # fmt: skip
    await asyncio.to_thread(wait_http, f"http://127.0.0.1:{port}/readyz", proc=proc, log=log)
    await bus.wait_for_service("echo", timeout_s=10)
    pings = bus.publisher(topic("diag.ping"))
    pongs = bus.subscribe(topic("diag.pong"))
    payload = np.arange(64, dtype=np.uint8)
    received: dict[int, Ping] = {}
    sent_seqs: list[int] = []
    deadline = time.monotonic() + 10
    while len(received) < 5 and time.monotonic() < deadline:
        header = pings.header()
        sent_seqs.append(header.seq)
        pings.put(
            Ping(
                header=header,
                sent_monotonic_ns=time.monotonic_ns(),
                payload=payload,
                checksum=zlib.crc32(payload),
            )
        )
        try:
            pong = (await asyncio.wait_for(pongs.get(), 0.5)).message
        except TimeoutError:
            continue
        assert pong.echo_of_seq is not None
        received[pong.echo_of_seq] = pong
    assert len(received) >= 5, f"only {len(received)} echoes"
    for seq, pong in received.items():
        assert seq in sent_seqs
        assert isinstance(pong, Ping)
        assert pong.header.source == "echo"
        np.testing.assert_array_equal(pong.payload, payload)
        assert pong.payload.dtype == np.uint8
        assert pong.checksum == zlib.crc32(payload)


async def test_image_sized_message_round_trip_between_processes(
    bus: Bus, endpoint: str, cell: str, processes: Processes
) -> None:
    start_relay(processes, endpoint, cell)
    rng = np.random.default_rng(1)
    await publish_until_relayed(bus, lambda h: frame_set(h, rng))
    pub = bus.publisher(topic("camera.frames"))
    out = bus.subscribe(topic("policy.observations"), depth=8)
    sent = [frame_set(pub.header(), rng) for _ in range(3)]
    for fs in sent:
        pub.put(fs)
        got = (await asyncio.wait_for(out.get(), 5)).message
        assert isinstance(got, Observation)
        assert got.frames == fs
        assert got.frames.header == fs.header
        for mine, theirs in zip(fs.frames, got.frames.frames, strict=True):
            assert theirs.pixels is not None and theirs.pixels.shape == (256, 256, 3)
            np.testing.assert_array_equal(theirs.pixels, mine.pixels)


async def test_malformed_and_wrong_version_payloads_are_rejected_and_counted(
    bus: Bus, endpoint: str, cell: str, processes: Processes
) -> None:
    url, _, log = start_relay(processes, endpoint, cell)
    rng = np.random.default_rng(2)
    await publish_until_relayed(bus, lambda h: frame_set(h, rng, size=8))
    pub = bus.publisher(topic("camera.frames"))
    out = bus.subscribe(topic("policy.observations"), depth=8)
    key = topic("camera.frames").key(cell)
    good = frame_set(pub.header(), rng, size=8)
    wire_v1 = encoding_of(FrameSet)
    bad: list[tuple[bytes, str]] = [
        (b"definitely not a frame set", wire_v1),  # malformed bytes, right encoding
        (encode(good)[:-10], wire_v1),  # truncated payload
        (encode(good), wire_v1.replace("/1", "/2")),  # a schema version this process cannot read
        (encode(good), "application/json"),  # not a vlacell payload at all
        (encode(Ping(header=good.header, sent_monotonic_ns=0, payload=np.zeros(1, np.uint8), checksum=0)),
         encoding_of(Ping)),  # another schema on this topic
    ]  # fmt: skip
    # Raw puts through a separate plain Zenoh session, exactly as a foreign or buggy publisher would.
    with zenoh.open(connector(endpoint).zenoh_config()) as raw:
        await asyncio.sleep(0.5)
        for payload, enc in bad:
            raw.put(
                key, payload, encoding=zenoh.Encoding(enc), congestion_control=zenoh.CongestionControl.BLOCK
            )
        await asyncio.sleep(0.3)
        pub.put(good)
        got = (await asyncio.wait_for(out.get(), 5)).message
    assert got.frames.header == good.header, "the subscriber must deliver the next good message"
    assert out.get_nowait() is None, "no bad payload may be delivered"
    text = await asyncio.to_thread(lambda: httpx.get(f"{url}/metrics", timeout=5).text)
    assert metric(text, "vlacell_bus_rejected_total", "camera.frames") == len(bad)
    ready = await asyncio.to_thread(lambda: httpx.get(f"{url}/readyz", timeout=5))
    assert ready.status_code == 200, "rejections must not stop the service"
    rejection = ready.json()["rejections"][key]
    assert rejection["count"] == len(bad) and rejection["last"]
    logged = log.read_text()
    assert logged.count("rejected message") >= 1
    assert "incompatible schema version" in logged or "bad magic" in logged


async def test_a_payload_over_its_topics_bound_is_refused_before_it_is_copied(
    bus: Bus, endpoint: str
) -> None:
    """Over real Zenoh: a 7 MB payload on the chunk topic (bound 4.4 MB) is refused by size on the delivery thread,
    counted with its reason; a good chunk right after it arrives."""
    receiver = Bus(connector(endpoint), cell=bus.cell, service="robot")
    await receiver.open()
    try:
        chunks = receiver.subscribe(topic("policy.actions"), depth=4)
        raw = bus.raw_publisher(topic("policy.actions").key(bus.cell))
        pub = bus.publisher(topic("policy.actions"))
        await pub.wait_matched(timeout_s=10)
        raw.put(b"\0" * 7_000_000, encoding_of(ActionChunk))
        header = pub.header()
        good = ActionChunk(header=header, observation_stamp_ns=header.stamp_ns, action_names=("x",),
                           target_stamps_ns=np.array([header.stamp_ns + 1]),
                           actions=np.zeros((1, 1), np.float32))  # fmt: skip
        pub.put(good)
        got = (await asyncio.wait_for(chunks.get(), 5)).message
        assert got.header == good.header
        # the raw publisher sends at replay priority, the chunk at real-time: the chunk may overtake it
        await _wait_until(lambda: chunks.counters.rejected > 0, 5, "the oversized payload's rejection")
        assert chunks.get_nowait() is None
        assert chunks.counters.rejected == 1 and chunks.counters.bytes_received > 7_000_000
        assert "a payload of 7000000 bytes is over policy.actions's bound" in chunks.counters.last_rejection
    finally:
        await receiver.close()


async def test_slow_subscriber_on_latest_topic_drops_oldest_and_never_blocks_publisher(
    bus: Bus, endpoint: str, cell: str, processes: Processes
) -> None:
    url, _, _ = start_relay(processes, endpoint, cell, delay_ms=100)
    rng = np.random.default_rng(3)
    await publish_until_relayed(bus, lambda h: frame_set(h, rng, size=64))
    pub = bus.publisher(topic("camera.frames"))
    out = bus.subscribe(topic("policy.observations"), depth=256)
    n = 200
    sets = [frame_set(pub.header(), rng, size=64) for _ in range(n)]
    put_s: list[float] = []
    for fs in sets:
        start = time.perf_counter()
        pub.put(fs)
        put_s.append(time.perf_counter() - start)
        await asyncio.sleep(0.002)
    # The consumer takes 100 ms per message; a blocking publisher would need ~20 s for 200 puts.
    assert max(put_s) < 0.1, f"a put took {max(put_s) * 1e3:.0f} ms: the publisher was blocked"
    relayed: list[int] = []
    last = sets[-1].header.seq
    deadline = time.monotonic() + 10
    while (not relayed or relayed[-1] != last) and time.monotonic() < deadline:
        try:
            relayed.append((await asyncio.wait_for(out.get(), 1)).message.frames.header.seq)
        except TimeoutError:
            continue
    assert relayed and relayed[-1] == last, f"the newest message must get through (got {relayed[-5:]})"
    assert len(relayed) < n // 4, (
        f"a slow consumer on a latest-wins topic must skip messages ({len(relayed)})"
    )
    assert relayed == sorted(relayed), "what gets through stays in order"
    text = await asyncio.to_thread(lambda: httpx.get(f"{url}/metrics", timeout=5).text)
    # skipped by design: counted as superseded, not as drops (those would mean a real loss)
    assert metric(text, "vlacell_bus_superseded_total", "camera.frames") > 0
    assert metric(text, "vlacell_bus_dropped_total", "camera.frames") == 0


async def test_liveliness_sees_a_service_appear_and_vanish(
    bus: Bus, endpoint: str, cell: str, processes: Processes
) -> None:
    proc, _ = processes.start(
        "-m", "vlacell.tools.cli", "echo", "--cell", cell, "--bus.connect", endpoint, "--no-bus.multicast-scouting",
        "--http-port", "0", name="echo",
    )  # fmt: skip
    await bus.wait_for_service("echo", timeout_s=20)
    assert "echo" in bus.alive() and "tester" in bus.alive()
    proc.terminate()
    await bus.wait_for_service("echo", present=False, timeout_s=5)
    assert "echo" not in bus.alive()


async def test_two_cells_on_one_network_do_not_hear_each_other(endpoint: str) -> None:
    a = Bus(listener(endpoint), cell="cella", service="a")
    b = Bus(connector(endpoint), cell="cellb", service="b")
    control = Bus(connector(endpoint), cell="cella", service="control")
    await a.open()
    await b.open()
    await control.open()
    try:
        sub_b = b.subscribe(topic("diag.ping"))
        sub_control = control.subscribe(topic("diag.ping"))  # positive control: same cell, other process side
        pub_a = a.publisher(topic("diag.ping"))
        await pub_a.wait_matched(timeout_s=10)
        for _ in range(5):
            pub_a.put(
                Ping(header=pub_a.header(), sent_monotonic_ns=0, payload=np.zeros(4, np.uint8), checksum=0)
            )
        for _ in range(5):  # routing works: every ping reaches the subscriber of cell a ...
            await asyncio.wait_for(sub_control.get(), 5)
        await control.wait_for_service("a", timeout_s=5)
        # ... and, after that, none has reached cell b, nor has a's presence
        assert sub_b.get_nowait() is None
        assert sub_b.counters.received == 0
        assert "a" not in b.alive()
    finally:
        await control.close()
        await b.close()
        await a.close()


def test_counters_are_json_serialisable_snapshots() -> None:
    from vlacell.core.bus import TopicCounters

    counters = TopicCounters("vlacell/x/diag/ping", "diag.ping")
    counters.add(sent=2, bytes_sent=10)
    snap = counters.snapshot()
    assert json.loads(json.dumps(snap))["sent"] == 2


async def test_raw_subscription_sees_exact_bytes_and_encoding(endpoint: str, cell: str) -> None:
    a = Bus(listener(endpoint), cell=cell, service="a")
    b = Bus(connector(endpoint), cell=cell, service="b")
    await a.open()
    await b.open()
    try:
        raw = b.subscribe_raw(f"{topic('diag.ping').pattern(cell)}")
        with pytest.raises(ValueError, match="outside cell"):
            b.subscribe_raw(topic("diag.ping").pattern("elsewhere"))
        pub = a.publisher(topic("diag.ping"))
        ping = Ping(
            header=pub.header(), sent_monotonic_ns=1, payload=np.arange(10, dtype=np.uint8), checksum=0
        )
        deadline = time.monotonic() + 10
        sample = None
        while sample is None and time.monotonic() < deadline:
            pub.put(ping)
            try:
                sample = await asyncio.wait_for(raw.get(), 0.3)
            except TimeoutError:
                continue
        assert sample is not None
        assert sample.payload == encode(ping)
        assert sample.encoding == encoding_of(Ping)
        assert sample.key == topic("diag.ping").key(cell)
    finally:
        await b.close()
        await a.close()


async def test_callback_subscription_runs_on_zenoh_thread_without_a_queue(
    bus: Bus, endpoint: str, cell: str, processes: Processes
) -> None:
    import threading

    got: list[tuple[int, str]] = []
    done = asyncio.Event()
    loop = asyncio.get_running_loop()

    def on_pong(received: Any) -> None:
        got.append((received.message.echo_of_seq, threading.current_thread().name))
        loop.call_soon_threadsafe(done.set)

    pongs = bus.subscribe(topic("diag.pong"), callback=on_pong)
    processes.start(
        "-m", "vlacell.tools.cli", "echo", "--cell", cell, "--bus.connect", endpoint, "--no-bus.multicast-scouting",
        "--http-port", "0", name="echo",
    )  # fmt: skip
    await bus.wait_for_service("echo", timeout_s=20)
    pings = bus.publisher(topic("diag.ping"))
    deadline = time.monotonic() + 10
    while not done.is_set() and time.monotonic() < deadline:
        pings.put(Ping(header=pings.header(), sent_monotonic_ns=0, payload=np.zeros(4, np.uint8), checksum=0))
        try:
            await asyncio.wait_for(done.wait(), 0.3)
        except TimeoutError:
            continue
    assert got and got[0][1] != threading.current_thread().name
    from vlacell.core.bus import BusError

    with pytest.raises(BusError, match="callback"):
        await pongs.get()
