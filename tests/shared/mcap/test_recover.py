"""Recovering crashed episode files into complete ones."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.harness.paths import REPO
from tests.harness.samples import T0, mixed_messages, write_episode
from tests.shared.mcap.test_reader import CUTS, WRITE_AND_DIE, chunk_ends, cut_points, seen
from vlacell.mcap.reader import RecordingError, open_episode
from vlacell.mcap.recover import NOTHING_TO_RECOVER, corrupt_name, is_complete, recover, recovered_name


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("finished") / "ep.mcap"
    write_episode(path, mixed_messages(40), chunk_size=8192)
    return path


def test_a_complete_file_has_nothing_to_recover(tmp_path: Path, finished: Path) -> None:
    copy = tmp_path / "ep.mcap"
    copy.write_bytes(finished.read_bytes())
    assert is_complete(copy)
    report = recover(copy, keep_original=True)
    assert not report.recovered and report.reason == NOTHING_TO_RECOVER
    assert copy.read_bytes() == finished.read_bytes()
    assert not corrupt_name(copy).exists()


@pytest.mark.parametrize("where", CUTS)
def test_a_cut_file_becomes_complete_with_every_kept_message(
    tmp_path: Path, finished: Path, where: str
) -> None:
    cut = cut_points(finished)[where]
    original = finished.read_bytes()[:cut]
    path = tmp_path / "ep.mcap"
    path.write_bytes(original)
    assert not is_complete(path)
    truncated = open_episode(path)
    want = seen(list(truncated.iter_messages()))
    report = recover(path)
    out = recovered_name(path)
    assert report.recovered and report.dst == out and report.kept is None
    assert path.read_bytes() == original, "the original is left as it was"
    assert report.messages == len(want) and report.original_size == len(original)
    assert report.last_log_time_ns == (max(t for _, t, _, _ in want) if want else None)
    assert is_complete(out)
    episode = open_episode(out)
    assert not episode.truncated
    assert seen(list(episode.iter_messages())) == want
    assert episode.topics() == truncated.topics()
    recovery = episode.metadata["vlacell.recovery"]
    assert recovery["messages_kept"] == str(len(want))
    assert recovery["original_size_bytes"] == str(len(original))
    assert recovery["reason"] == truncated.truncated_reason
    if where == "in-header":
        assert "vlacell.episode" not in episode.metadata
    else:
        assert episode.metadata["vlacell.episode"]["id"] == "ep-0001"
    if where == "in-header":  # no header: nothing says vlacell wrote it, so it is not labelled
        assert "vlacell.outcome" not in episode.metadata
        return
    outcome = episode.metadata["vlacell.outcome"]
    if where in ("in-summary", "in-footer"):
        assert outcome["outcome"] == "success"  # the episode had stopped; only the summary was lost
    else:
        assert outcome["outcome"] == "crashed" and "recovered" in outcome["notes"]
    assert not list(tmp_path.glob(".*recovering*"))
    assert recover(out).reason == NOTHING_TO_RECOVER
    with pytest.raises(FileExistsError):
        recover(path)
    assert recover(path, overwrite=True).dst == out


def test_the_original_can_be_kept_or_left_in_place(tmp_path: Path, finished: Path) -> None:
    original = finished.read_bytes()[: cut_points(finished)["mid-file"]]
    path = tmp_path / "ep.mcap"
    path.write_bytes(original)
    report = recover(path, in_place=True, keep_original=True)
    assert report.kept == tmp_path / "ep.mcap.corrupt" and report.kept.read_bytes() == original
    assert is_complete(path) and report.dst == path

    other = tmp_path / "other.mcap"
    other.write_bytes(original)
    fixed = tmp_path / "fixed.mcap"
    report = recover(other, fixed)
    assert report.dst == fixed and is_complete(fixed) and other.read_bytes() == original


@pytest.mark.parametrize("content", [b"", b"GARBAGE" * 100], ids=["empty", "garbage"])
def test_garbage_is_a_recording_error(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    assert not is_complete(path)
    with pytest.raises(RecordingError, match="not an MCAP file") as info:
        recover(path)
    assert str(path) in str(info.value)
    assert path.read_bytes() == content
    assert not is_complete(tmp_path / "missing.mcap")


@pytest.mark.integration
def test_a_killed_writer_s_file_recovers(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    subprocess.run([sys.executable, "-c", WRITE_AND_DIE, str(path)], cwd=REPO, check=True, timeout=60)
    report = recover(path, in_place=True)
    assert report.recovered and report.messages == 7 and report.last_log_time_ns == T0 + 6
    episode = open_episode(path)
    assert [r.log_time_ns for r in episode.iter_messages()] == [T0 + i for i in range(7)]
    assert episode.metadata["vlacell.outcome"]["outcome"] == "crashed"
    assert episode.metadata["vlacell.outcome"]["stopped_ns"] == str(T0 + 6)


def test_a_real_episode_with_a_damaged_chunk_keeps_everything_else(tmp_path: Path, finished: Path) -> None:
    """One flipped byte in the middle of a recorded episode's third chunk: the recovered copy has every message
    before the damage and after it, exactly as recorded; only that chunk's are gone, and the report says so."""
    ends = chunk_ends(finished)
    assert len(ends) >= 5, "the sample has chunks on both sides of the damage"
    want = seen(list(open_episode(finished).iter_messages()))
    data = bytearray(finished.read_bytes())
    start, end, lost = ends[2]
    data[(start + end) // 2] ^= 0xFF
    path = tmp_path / "ep.mcap"
    path.write_bytes(bytes(data))
    damaged = open_episode(path)
    assert not damaged.truncated and [d.what.split(":")[0] for d in damaged.damage] == [
        f"chunk 2 at byte {start}"
    ]
    before = sum(n for _, _, n in ends[:2])
    report = recover(path, in_place=True, keep_original=True)
    assert report.recovered and report.dropped == 1 and report.messages == len(want) - lost
    episode = open_episode(path)
    assert episode.scan.sound
    got = seen(list(episode.iter_messages()))
    assert got[:before] == want[:before], "everything up to the damage survives"
    # A message whose image records were written into the lost chunk (the chunk boundary fell between them) cannot
    # be rebuilt: it is left out and named, never made up; everything else after the damage is exact.
    orphaned = {int(o.split(" at ")[1].split(":")[0]) for o in episode.orphans}
    assert len(orphaned) <= 1 and all("is not in the recording" in o for o in episode.orphans), (
        episode.orphans
    )
    assert sum(n for _, _, n in ends) == len(want), "the chunk table counts every message"
    assert got[before:] == [m for m in want[before + lost :] if m[1] not in orphaned], (
        "and everything after it"
    )
    assert episode.metadata["vlacell.outcome"]["outcome"] == "success", "a finished episode stays as it ended"
    assert "chunk 2" in episode.metadata["vlacell.recovery"]["dropped"]
