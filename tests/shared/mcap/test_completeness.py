"""Counting what a recording lacks from each publisher's sequence numbers."""

from __future__ import annotations

import struct

import pytest

from tests.harness.samples import robot_state
from vlacell.contracts.messages import DecodeError, encode, peek_header
from vlacell.mcap.completeness import GapCounter, from_metadata


@pytest.mark.parametrize(
    ("seqs", "missing", "restarts", "duplicates"),
    [
        ([0, 1, 2, 3], 0, 0, 0),
        ([5, 6, 7], 0, 0, 0),  # the recording starts mid-stream: nothing before the first counts
        ([0, 2, 3, 7], 1 + 3, 0, 0),
        ([0, 1, 1, 2], 0, 0, 1),
        ([8, 9, 0, 1, 3], 1, 1, 0),  # the publisher restarted, then lost one
        ([0], 0, 0, 0),
    ],
)
def test_gaps_restarts_and_duplicates(seqs: list[int], missing: int, restarts: int, duplicates: int) -> None:
    counter = GapCounter()
    for seq in seqs:
        counter.observe_seq("k from s", seq)
    stream = counter.streams["k from s"]
    assert (stream.missing, stream.restarts, stream.duplicates) == (missing, restarts, duplicates)
    assert stream.received == len(seqs) and stream.first_seq == seqs[0] and stream.last_seq == seqs[-1]
    assert counter.missing == missing


def test_streams_are_per_key_and_source_and_the_record_round_trips() -> None:
    counter = GapCounter()
    for seq in (0, 1, 4):
        counter.observe("vlacell/c/robot/state", encode(robot_state(seq=seq)))
    for seq in (0, 1, 2):  # another publisher on the same key: its own sequence
        counter.observe("vlacell/c/robot/state", encode(robot_state(seq=seq).model_copy(
            update={"header": robot_state(seq=seq).header.model_copy(update={"source": "replay"})})))  # fmt: skip
    counter.observe("vlacell/c/robot/state", b"not a payload")
    back = from_metadata(counter.metadata())
    assert back.missing == 2 and back.unreadable == 1
    assert back.streams["vlacell/c/robot/state from robot"].missing == 2
    assert back.streams["vlacell/c/robot/state from replay"].missing == 0
    assert back.summary() == "2 messages missing: vlacell/c/robot/state from robot 2 of 5"
    assert from_metadata(GapCounter().metadata()).summary() == "complete: no gaps in 0 streams"
    with pytest.raises(ValueError, match="malformed"):
        from_metadata({"missing": "1"})


def test_peek_header_reads_the_header_alone_and_refuses_what_is_not_ours() -> None:
    payload = encode(robot_state(seq=42, stamp_ns=1234))
    assert peek_header(payload) == ("robot", 42, 1234)
    for bad in (b"", b"VLC\x01" + struct.pack("<I", 999), b"XXXX" + payload[4:],
                b"VLC\x01" + struct.pack("<I", 2) + b"{}", b"VLC\x01" + struct.pack("<I", 4) + b"[1,2"):  # fmt: skip
        with pytest.raises(DecodeError):
            peek_header(bad)
