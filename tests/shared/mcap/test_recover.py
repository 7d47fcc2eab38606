"""Recovering crashed episode files into complete ones."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.harness.paths import REPO
from tests.harness.samples import T0, mixed_messages, write_episode
from tests.shared.mcap.test_reader import CUTS, WRITE_AND_DIE, cut_points, seen
from vlacell.mcap.reader import RecordingError, open_episode
from vlacell.mcap.recover import NOTHING_TO_RECOVER, corrupt_name, is_complete, recover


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
    assert report.recovered and report.dst == path and report.kept is None
    assert report.messages == len(want) and report.original_size == len(original)
    assert report.last_log_time_ns == (max(t for _, t, _, _ in want) if want else None)
    assert is_complete(path)
    episode = open_episode(path)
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
    outcome = episode.metadata["vlacell.outcome"]
    if where in ("in-summary", "in-footer"):
        assert outcome["outcome"] == "success"  # the episode had stopped; only the summary was lost
    else:
        assert outcome["outcome"] == "crashed" and "recovered" in outcome["notes"]
    assert not list(tmp_path.glob(".*recovering*"))
    assert recover(path).reason == NOTHING_TO_RECOVER


def test_the_original_can_be_kept_or_left_in_place(tmp_path: Path, finished: Path) -> None:
    original = finished.read_bytes()[: cut_points(finished)["mid-file"]]
    path = tmp_path / "ep.mcap"
    path.write_bytes(original)
    report = recover(path, keep_original=True)
    assert report.kept == tmp_path / "ep.mcap.corrupt" and report.kept.read_bytes() == original
    assert is_complete(path)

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
    report = recover(path)
    assert report.recovered and report.messages == 7 and report.last_log_time_ns == T0 + 6
    episode = open_episode(path)
    assert [r.log_time_ns for r in episode.iter_messages()] == [T0 + i for i in range(7)]
    assert episode.metadata["vlacell.outcome"]["outcome"] == "crashed"
    assert episode.metadata["vlacell.outcome"]["stopped_ns"] == str(T0 + 6)
