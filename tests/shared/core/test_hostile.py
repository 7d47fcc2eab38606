"""Hostile input on every key of the topic table: each poison payload is rejected (counted, with its reason) and
the next good message on the same key is still delivered. On the in-memory network, so every row is cheap."""

from __future__ import annotations

import json
import struct
from collections.abc import AsyncIterator
from typing import Any

import numpy as np
import pytest

from tests.harness.samples import samples
from vlacell.contracts.limits import MAX_CHUNK_STEPS, MAX_STAMP_NS
from vlacell.contracts.messages import ActionChunk, Message, Ping, encode, encoding_of
from vlacell.contracts.messages.codec import MAGIC
from vlacell.contracts.topics import TOPICS, Topic
from vlacell.core.bus import Bus, BusError
from vlacell.core.memory import MemoryNetwork
from vlacell.core.settings import BusSettings

SAMPLES: dict[str, Message] = {type(m).SCHEMA: m for m in samples().values()}


def raw_body(text: str) -> bytes:
    """A payload with the right framing around an arbitrary JSON head (no blobs)."""
    head = text.encode()
    return struct.pack("<4sI", MAGIC, len(head)) + head


def deep(depth: int) -> str:
    return '{"blobs": [], "body": ' + "[" * depth + "]" * depth + "}"


def poisons(topic: Topic[Any], good: Message) -> dict[str, tuple[bytes, str]]:
    """Every hostile payload for ``topic``: name -> (payload, encoding)."""
    enc = encoding_of(topic.message)
    wire = encode(good)
    header = good.header.model_dump()
    out = {
        "garbage": (b"\x00\x01 definitely not a message", enc),
        "empty": (b"", enc),
        "truncated": (wire[: len(wire) // 2], enc),
        "bad-magic": (b"XXX\x01" + wire[4:], enc),
        "head-past-end": (struct.pack("<4sI", MAGIC, 10**6) + b"{}", enc),
        "not-json": (raw_body("{not json"), enc),
        "deep-100000": (raw_body(deep(100_000)), enc),
        "deep-40": (raw_body(deep(40)), enc),
        "int-5000-digits": (raw_body('{"blobs": [], "body": {"x": ' + "9" * 5000 + "}}"), enc),
        "int-beyond-int64": (raw_body('{"blobs": [], "body": {"x": ' + str(2**70) + "}}"), enc),
        "blob-out-of-range": (raw_body('{"blobs": [[0, 99999999]], "body": {}}'), enc),
        "too-many-blobs": (raw_body(json.dumps({"blobs": [[0, 0]] * 300, "body": {}})), enc),
        "wrong-version": (wire, enc.rsplit("/", 1)[0] + "/99"),
        "foreign-schema": (wire, "application/x-vlacell;vlacell.nope.Nope/1"),
        "not-vlacell": (wire, "application/json"),
        "stamp-negative": (stamped(good, header, -1), enc),
        "stamp-overflow": (stamped(good, header, 2**63 + 5), enc),
        "stamp-past-bound": (stamped(good, header, MAX_STAMP_NS + 1), enc),
    }
    if topic.message is ActionChunk:
        assert isinstance(good, ActionChunk)
        n = 200_000
        huge = ActionChunk.model_construct(
            header=good.header, observation_stamp_ns=good.observation_stamp_ns, action_names=good.action_names,
            target_stamps_ns=good.observation_stamp_ns + np.arange(1, n + 1, dtype=np.int64),
            actions=np.zeros((n, len(good.action_names)), np.float32))  # fmt: skip
        wide = ActionChunk.model_construct(
            header=good.header, observation_stamp_ns=0, action_names=good.action_names,
            target_stamps_ns=np.array([-9 * 10**18, 9 * 10**18], dtype=np.int64),
            actions=np.zeros((2, len(good.action_names)), np.float32))  # fmt: skip
        far = ActionChunk.model_construct(
            header=good.header, observation_stamp_ns=good.observation_stamp_ns, action_names=good.action_names,
            target_stamps_ns=good.observation_stamp_ns + np.array([1, 3600 * 10**9], dtype=np.int64),
            actions=np.zeros((2, len(good.action_names)), np.float32))  # fmt: skip
        nan = ActionChunk.model_construct(**{**_fields(good), "actions": np.full_like(good.actions, np.nan)})
        out |= {
            f"chunk-{MAX_CHUNK_STEPS * 200}-steps": (encode(huge), enc),
            "chunk-stamps-int64-edges": (encode(wide), enc),
            "chunk-one-hour-ahead": (encode(far), enc),
            "chunk-nan": (encode(nan), enc),
        }
    return out


def stamped(good: Message, header: dict[str, Any], stamp: int) -> bytes:
    """``good`` with its header's stamp replaced (built without validation, as an attacker would)."""
    return encode(type(good).model_construct(**{**_fields(good), "header": _hdr(header, stamp)}))


def _fields(message: Message) -> dict[str, Any]:
    return dict(message.__dict__)


def _hdr(header: dict[str, Any], stamp: int) -> Any:
    from vlacell.contracts.messages import Header

    return Header.model_construct(**{**header, "stamp_ns": stamp})


@pytest.fixture
async def pair() -> AsyncIterator[tuple[Bus, Bus]]:
    network = MemoryNetwork()
    sender = Bus(BusSettings(), cell="c", service="attacker", transport=network.transport())
    receiver = Bus(BusSettings(), cell="c", service="victim", transport=network.transport())
    await sender.open()
    await receiver.open()
    yield sender, receiver
    await receiver.close()
    await sender.close()


@pytest.mark.parametrize("name", sorted(TOPICS))
async def test_every_key_rejects_every_poison_and_delivers_the_next_good_message(
    pair: tuple[Bus, Bus], name: str
) -> None:
    sender, receiver = pair
    topic = TOPICS[name]
    good = SAMPLES[topic.message.SCHEMA]
    params: dict[str, str] = dict.fromkeys(topic.placeholders, "top")
    sub = receiver.subscribe(topic, depth=64, delivery=None, callback=None, **params)
    raw = sender.raw_publisher(topic.key("c", **params))
    table = poisons(topic, good)
    for label, (payload, encoding) in table.items():
        before = sub.counters.rejected
        raw.put(payload, encoding)
        assert sub.counters.rejected == before + 1, f"{name}: {label} was not rejected"
        assert sub.counters.last_rejection, f"{name}: {label} left no reason"
        assert sub.get_nowait() is None, f"{name}: {label} was delivered"
    raw.put(encode(good), encoding_of(topic.message))  # the positive control: the next good message arrives
    got = sub.get_nowait()
    assert got is not None and encode(got.message) == encode(good)
    assert sub.counters.rejected == len(table) and sub.counters.dropped == 0


async def test_an_encoding_too_long_for_the_network_is_refused_at_the_sender(pair: tuple[Bus, Bus]) -> None:
    """Zenoh panics on a 300-character encoding (a foreign recording's): the bus never hands it over."""
    sender, receiver = pair
    sub = receiver.subscribe(TOPICS["diag.ping"])
    raw = sender.raw_publisher(TOPICS["diag.ping"].key("c"))
    with pytest.raises(BusError, match="300 characters cannot be published"):
        raw.put(b"x", "application/x-vlacell;" + "x" * 278)
    assert sub.counters.received == 0
    raw.put(encode(SAMPLES["vlacell.diag.Ping"]), encoding_of(Ping))  # positive control
    assert sub.get_nowait() is not None


def test_the_table_covers_every_topic_and_every_message_has_a_sample() -> None:
    assert {t.message.SCHEMA for t in TOPICS.values()} <= set(SAMPLES)


@pytest.mark.parametrize("name", sorted(n for n, t in TOPICS.items() if t.max_bytes < 64 << 20))
async def test_a_payload_over_the_topics_bound_is_refused_unread(pair: tuple[Bus, Bus], name: str) -> None:
    """A valid message padded one byte past the topic's bound: refused by size (counted, with the reason), never
    decoded; the bound itself still passes (the positive control)."""
    sender, receiver = pair
    topic = TOPICS[name]
    good = encode(SAMPLES[topic.message.SCHEMA])
    params: dict[str, str] = dict.fromkeys(topic.placeholders, "top")
    sub = receiver.subscribe(topic, depth=8, delivery=None, callback=None, **params)
    raw = sender.raw_publisher(topic.key("c", **params))
    raw.put(good + b"\0" * (topic.max_bytes + 1 - len(good)), encoding_of(topic.message))
    assert sub.counters.rejected == 1 and sub.get_nowait() is None
    assert f"over {name}'s bound of {topic.max_bytes} bytes" in sub.counters.last_rejection
    assert sub.counters.bytes_received == topic.max_bytes + 1
    raw.put(good + b"\0" * (topic.max_bytes - len(good)), encoding_of(topic.message))
    got = sub.get_nowait()
    assert got is not None and encode(got.message) == good, (
        "a payload at the bound is read (trailing bytes ignored)"
    )


def test_a_valid_chunk_of_the_largest_shape_fits_its_topics_bound() -> None:
    """The chunk bound follows from the message bounds: the biggest valid chunk (1000 steps, 1024 dimensions,
    names of 64 characters) is under it, so the size check never refuses a message the model accepts."""
    names = tuple(f"{i:064d}" for i in range(1024))
    stamps = 10**18 + np.arange(1, MAX_CHUNK_STEPS + 1, dtype=np.int64) * 1_000_000
    biggest = ActionChunk(header=SAMPLES["vlacell.policy.ActionChunk"].header, observation_stamp_ns=10**18,
                          action_names=names, target_stamps_ns=stamps,
                          actions=np.zeros((MAX_CHUNK_STEPS, 1024), np.float32))  # fmt: skip
    assert len(encode(biggest)) < TOPICS["policy.actions"].max_bytes
