"""The reader and recovery over every shape of MCAP file the specification allows, and over damaged copies.

Files come from the official ``mcap`` writer (:mod:`tests.harness.mcap_shapes`); what a correct reader must get
from each is computed with the official stream reader, so these tests do not grade the reader by itself.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from tests.harness.mcap_shapes import Damaged, Sent, Shape, damaged, shapes
from vlacell.mcap.reader import EpisodeFile, RecordingError, is_complete, open_episode, scan
from vlacell.mcap.recover import NOTHING_TO_RECOVER, recover, recovered_name

SHAPES = shapes()
DAMAGED = damaged()


def read_all(episode: EpisodeFile) -> list[Sent]:
    out = []
    for record in episode.iter_messages():
        assert record.message is None and record.payload is not None, "foreign messages come back raw"
        out.append((record.key, record.log_time_ns, record.payload))
    return out


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize("shape", SHAPES, ids=[s.name for s in SHAPES])
def test_every_valid_shape_reads_completely(tmp_path: Path, shape: Shape) -> None:
    path = shape.write(tmp_path)
    found = scan(path)
    assert found.sound and found.complete and not found.damage and not found.stop, found.reason
    assert found.has_summary == shape.summary
    assert (found.profile, found.library) == ("ros2", "shapes-test-writer 1.0") and not found.vlacell
    assert is_complete(path)
    episode = open_episode(path)
    assert episode.foreign and not episode.truncated and not episode.damage
    assert read_all(episode) == shape.messages
    assert {c.topic: (c.message_encoding, c.schema_name, c.schema_encoding) for c in episode.channels()} == (
        shape.channels
    )
    assert {c.topic: c.count for c in episode.channels()} == shape.counts()
    assert episode.topics() == shape.counts()
    if shape.messages:
        assert (episode.start_ns, episode.end_ns) == (shape.messages[0][1], shape.messages[-1][1])
    else:
        assert (episode.start_ns, episode.end_ns) == (0, 0)
    assert [a.name for a in found.attachments] == shape.attachments
    assert all(a.crc_ok for a in found.attachments)
    assert list(episode.metadata) == shape.metadata
    topic = "/imu"
    if topic in shape.channels:  # a topic filter and a time window
        window = shape.messages[5][1], shape.messages[20][1]
        got = [
            (r.key, r.log_time_ns)
            for r in episode.iter_messages(keys=[topic], start_ns=window[0], end_ns=window[1])
        ]
        assert got == [(t, ts) for t, ts, _ in shape.messages if t == topic and window[0] <= ts <= window[1]]


@pytest.mark.parametrize("shape", SHAPES, ids=[s.name for s in SHAPES])
def test_a_valid_file_is_never_touched_by_recover(tmp_path: Path, shape: Shape) -> None:
    path = shape.write(tmp_path)
    before = digest(path)
    for kwargs in ({}, {"in_place": True}, {"dst": tmp_path / "out.mcap"}):
        report = recover(path, **kwargs)
        assert not report.recovered and report.reason == NOTHING_TO_RECOVER
    assert digest(path) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name], "nothing written next to it"


@pytest.mark.parametrize("broken", DAMAGED, ids=[d.name for d in DAMAGED])
def test_a_damaged_file_reads_up_to_its_damage_and_says_where(tmp_path: Path, broken: Damaged) -> None:
    path = broken.write(tmp_path)
    if broken.not_mcap:
        with pytest.raises(RecordingError, match="not an MCAP file"):
            open_episode(path)
        assert not is_complete(path)
        return
    episode = open_episode(path)
    found = episode.scan
    assert not found.sound and not is_complete(path)
    if broken.cut:
        assert not found.complete and found.stop and episode.truncated
    if broken.damage:
        assert found.complete and any(broken.damage in d.what for d in found.damage), found.damage
    assert read_all(episode) == broken.readable


@pytest.mark.parametrize("broken", DAMAGED, ids=[d.name for d in DAMAGED])
def test_recover_writes_a_sound_copy_beside_a_damaged_file(tmp_path: Path, broken: Damaged) -> None:
    path = broken.write(tmp_path)
    before = digest(path)
    if broken.not_mcap:
        with pytest.raises(RecordingError, match="not an MCAP file"):
            recover(path)
        assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]
        return
    report = recover(path)
    out = recovered_name(path)
    assert report.recovered and report.dst == out and digest(path) == before, "the original is untouched"
    original = scan(path)
    assert report.messages == len(broken.readable) and report.dropped == len(original.damage)
    assert report.dropped >= 1 if broken.damage else report.dropped == 0
    copy = open_episode(out)
    assert copy.scan.sound and read_all(copy) == broken.readable
    assert copy.scan.library == f"{original.library} (recovered by vlacell-recorder)".strip()
    assert "vlacell.outcome" not in copy.metadata, "a foreign file is not labelled as a crashed episode"
    recovery = copy.metadata["vlacell.recovery"]
    assert recovery["messages_kept"] == str(len(broken.readable)) and recovery["original_name"] == path.name
    kept = [a.name for a in original.attachments]
    assert [a.name for a in copy.scan.attachments] == kept, "sound attachments are kept"
    assert [m for m in copy.metadata if m != "vlacell.recovery"] == [m.name for m in original.metadata]
    assert recover(out).reason == NOTHING_TO_RECOVER
