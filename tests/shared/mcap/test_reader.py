"""Reading episodes back: typed messages equal to the published ones, filters, crashed and cut files."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.records import Message as McapMessage

from tests.harness.paths import REPO
from tests.harness.samples import KEY, T0, frame_set, mixed_messages, samples, write_episode
from vlacell.contracts.messages import Message, encode, encoding_of
from vlacell.mcap.reader import ChunkRef, EpisodeFile, Recorded, RecordingError, open_episode, read_chunk
from vlacell.mcap.writer import EpisodeWriter


def expected(
    messages: list[tuple[str, Message | tuple[bytes, str]]], times: list[int]
) -> list[tuple[str, int, bytes, str]]:
    out = []
    for (key, item), t in zip(messages, times, strict=True):
        if isinstance(item, Message):
            out.append((key, t, encode(item), encoding_of(type(item))))
        else:
            out.append((key, t, item[0], item[1]))
    return out


def seen(records: list[Recorded]) -> list[tuple[str, int, bytes, str]]:
    return [(r.key, r.log_time_ns, r.wire_payload(), r.encoding) for r in records]


def test_every_message_comes_back_as_published(tmp_path: Path) -> None:
    path = tmp_path / "ep.mcap"
    messages: list[tuple[str, Message | tuple[bytes, str]]] = [
        (f"{KEY}/{s}", m) for s, m in samples().items()
    ]
    messages.append((f"{KEY}/raw", (b"\xff\x00", "")))
    times = write_episode(path, messages)
    episode = open_episode(path)
    assert not episode.truncated and episode.truncated_reason is None
    records = list(episode.iter_messages())
    assert seen(records) == expected(messages, times)
    for record, (_, item) in zip(records, messages, strict=True):
        if isinstance(item, Message):
            assert record.payload is None and type(record.message) is type(item)
            assert record.publish_time_ns == item.header.stamp_ns
            if item == item:  # NaN arrays are never equal to themselves
                assert record.message == item
        else:
            assert record.message is None and record.payload == item[0]
            assert record.publish_time_ns == record.log_time_ns
    assert episode.metadata["vlacell.episode"]["id"] == "ep-0001"
    assert episode.topics() == {key: 1 for key, _ in messages}
    assert episode.key_schemas()[f"{KEY}/vlacell.camera.FrameSet"] == "vlacell.camera.FrameSet"
    assert f"{KEY}/raw" not in episode.key_schemas()
    assert (episode.start_ns, episode.end_ns, episode.duration_ns) == (
        times[0],
        times[-1],
        times[-1] - times[0],
    )


def test_key_and_time_filters(tmp_path: Path) -> None:
    path = tmp_path / "ep.mcap"
    messages = mixed_messages(30)
    times = write_episode(path, messages, chunk_size=8192)
    episode = open_episode(path)
    want = expected(messages, times)
    frames = list(episode.iter_messages(keys={f"{KEY}/frames"}))
    assert seen(frames) == [w for w in want if w[0] == f"{KEY}/frames"]
    assert [r.message for r in frames] == [m for k, m in messages if k == f"{KEY}/frames"]
    window = list(episode.iter_messages(start_ns=times[4], end_ns=times[12]))
    assert seen(window) == want[4:13]  # both ends inclusive
    assert list(episode.iter_messages(keys={"vlacell/nothing"})) == []
    assert seen(list(episode.iter_messages(keys=[f"{KEY}/raw"], start_ns=times[10]))) == [
        w for w in want[10:] if w[0] == f"{KEY}/raw"
    ]


@pytest.mark.parametrize("finish", [True, False], ids=["complete", "unfinished"])
def test_messages_come_in_log_time_order(tmp_path: Path, finish: bool) -> None:
    path = tmp_path / "ep.mcap"
    state = samples()["vlacell.robot.RobotState"]
    jitter = [0, 3, 1, 2, 7, 5, 6, 4, 9, 8] * 5
    writer = EpisodeWriter(path, chunk_size=2048)
    for i, j in enumerate(jitter):
        writer.write(f"{KEY}/{i}", encode(state), encoding_of(type(state)), T0 + (i // 10) * 10 + j)
    writer.flush()
    if finish:
        writer.close()
    episode = open_episode(path)
    assert episode.truncated is not finish
    times = [r.log_time_ns for r in episode.iter_messages()]
    assert times == sorted(T0 + (i // 10) * 10 + j for i, j in enumerate(jitter))
    if not finish:
        writer.close()


@pytest.mark.parametrize(
    "content",
    [b"", b"hello, this is not an MCAP file at all", b"\x89MCAP0\r\n" + b"\x00" * 40, b"\x89MCAP"],
    ids=["empty", "text", "magic-then-zeros", "short-magic"],
)
def test_garbage_is_a_recording_error_naming_the_file(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    with pytest.raises(RecordingError, match="not an MCAP file") as info:
        EpisodeFile(path)
    assert str(path) in str(info.value) and info.value.path == path


def test_a_missing_file_is_a_recording_error(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="cannot open"):
        EpisodeFile(tmp_path / "nope.mcap")


def chunk_ends(path: Path) -> list[tuple[int, int, int]]:
    """(chunk start, end of the chunk record, typed + raw messages in it) for each chunk of a complete file."""
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None
        out = []
        for index in summary.chunk_indexes:
            ref = ChunkRef(index.chunk_start_offset, index.chunk_length - 9, 0, 0)
            roles = [
                summary.channels[r.channel_id].metadata["vlacell.role"]
                for r in read_chunk(f, ref)
                if isinstance(r, McapMessage)
            ]
            count = sum(role in ("primary", "raw") for role in roles)
            out.append((index.chunk_start_offset, index.chunk_start_offset + index.chunk_length, count))
    return out


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[tuple[str, int, bytes, str]]]:
    path = tmp_path_factory.mktemp("finished") / "ep.mcap"
    messages = mixed_messages(40)
    times = write_episode(path, messages, chunk_size=8192)
    return path, expected(messages, times)


def cut_points(path: Path) -> dict[str, int]:
    ends = chunk_ends(path)
    size = path.stat().st_size
    middle = len(ends) // 2
    return {
        "in-header": 12,
        "in-first-chunk": ends[0][0] + 50,
        "in-first-message-index": ends[0][1] + 5,
        "before-second-chunk": ends[1][0],
        "mid-file": (ends[middle][0] + ends[middle][1]) // 2,
        "after-last-chunk": ends[-1][1],
        "in-summary": size - 200,
        "in-footer": size - 10,
    }


CUTS = [
    "in-header",
    "in-first-chunk",
    "in-first-message-index",
    "before-second-chunk",
    "mid-file",
    "after-last-chunk",
    "in-summary",
    "in-footer",
]


def kept_after_cut(path: Path, cut: int) -> int:
    return sum(count for _, end, count in chunk_ends(path) if end <= cut)


@pytest.mark.parametrize("where", CUTS)
def test_a_cut_file_reads_every_complete_chunk(
    tmp_path: Path, finished: tuple[Path, list[tuple[str, int, bytes, str]]], where: str
) -> None:
    path, want = finished
    cut = cut_points(path)[where]
    copy = tmp_path / "cut.mcap"
    copy.write_bytes(path.read_bytes()[:cut])
    episode = open_episode(copy)
    assert episode.truncated and episode.truncated_reason
    got = seen(list(episode.iter_messages()))
    kept = kept_after_cut(path, cut)
    assert got == want[:kept]
    assert sum(episode.topics().values()) == kept
    if where in ("in-summary", "in-footer"):
        assert episode.metadata["vlacell.outcome"]["outcome"] == "success"
    assert (kept == len(want)) == (where in ("after-last-chunk", "in-summary", "in-footer"))
    if where == "in-header":
        assert kept == 0 and episode.metadata == {}


def test_a_damaged_last_chunk_is_named_and_the_chunks_before_it_are_read(
    tmp_path: Path, finished: tuple[Path, list[tuple[str, int, bytes, str]]]
) -> None:
    path, want = finished
    ends = chunk_ends(path)
    data = bytearray(path.read_bytes()[: ends[2][1]])
    data[ends[2][0] + 80 : ends[2][0] + 90] = b"\x00" * 10  # inside the third chunk's compressed data
    copy = tmp_path / "torn.mcap"
    copy.write_bytes(bytes(data))
    episode = open_episode(copy)
    assert episode.truncated and "no footer" in (episode.truncated_reason or "")
    assert [d.what.split(":")[0] for d in episode.damage] == [f"chunk 2 at byte {ends[2][0]}"]
    assert seen(list(episode.iter_messages())) == want[: ends[0][2] + ends[1][2]]


WRITE_AND_DIE = """
import os, sys
from pathlib import Path
from vlacell.mcap.writer import EpisodeWriter
from vlacell.contracts.messages import encode, encoding_of
from tests.harness.samples import KEY, T0, frame_set
writer = EpisodeWriter(Path(sys.argv[1]), chunk_size=1 << 30, fsync=True)
writer.add_metadata("vlacell.episode", {"id": "ep-killed"})
for i in range(10):
    fs = frame_set(seq=i)
    writer.write(f"{KEY}/frames", encode(fs), encoding_of(type(fs)), T0 + i)
    if i == 6:
        writer.flush()
os._exit(0)  # like SIGKILL: no close, no atexit, no finalisers
"""


@pytest.mark.integration
def test_a_writer_killed_mid_episode_leaves_a_readable_file(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    subprocess.run([sys.executable, "-c", WRITE_AND_DIE, str(path)], cwd=REPO, check=True, timeout=60)
    episode = open_episode(path)
    assert episode.truncated and episode.metadata == {"vlacell.episode": {"id": "ep-killed"}}
    records = list(episode.iter_messages())
    assert [r.log_time_ns for r in records] == [T0 + i for i in range(7)]
    assert records[-1].message == frame_set(seq=6)
