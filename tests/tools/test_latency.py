"""``vlacell mcap latency``: every chunk followed from its capture to the first applied step, stage by stage."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.harness.samples import T0, frame_set, header, robot_state, write_episode
from vlacell.contracts.messages import ActionChunk, ChunkTiming, ControlMode, FrameSet, Message
from vlacell.tools import mcap_cmd
from vlacell.tools.latency import DETAIL_STAGES, chains, table

MS = 1_000_000
STEP = 33_333_333


def _frames(capture_ns: int, published_ns: int) -> FrameSet:
    fs = frame_set(stamp_ns=capture_ns + 3)  # its frames were captured at capture_ns + 0 and + 1
    return fs.model_copy(update={"header": header(1, published_ns, "camera")})


def _chunk(capture_ns: int, published_ns: int, steps: int = 5) -> ActionChunk:
    return ActionChunk(header=header(2, published_ns, "policy"), observation_stamp_ns=capture_ns,
                       action_names=("vx",), target_stamps_ns=capture_ns + STEP * np.arange(1, steps + 1),
                       actions=np.zeros((steps, 1), np.float32))  # fmt: skip


def _applied(
    obs_ns: int | None, at_ns: int, mode: ControlMode = ControlMode.CHUNK, received_ns: int | None = None
) -> Message:
    state = robot_state(stamp_ns=at_ns)
    return state.model_copy(
        update={
            "applied_observation_stamp_ns": obs_ns,
            "mode": mode,
            "applied_chunk_received_ns": received_ns,
        }
    )


def _timed_chunk(capture_ns: int, ms: tuple[int, int, int, int, int]) -> ActionChunk:
    """A chunk with the policy's stamps: (request, observation, inference start, end, published) ms after
    capture; its frame set was published 16 ms after capture."""
    request, observation, start, end, published = (capture_ns + m * MS for m in ms)
    timing = ChunkTiming(frameset_stamp_ns=capture_ns + 16 * MS, request_ns=request, observation_ns=observation,
                         inference_start_ns=start, inference_end_ns=end)  # fmt: skip
    return _chunk(capture_ns, published).model_copy(update={"timing": timing})


def timed_episode() -> list[Message]:
    """Two chunks recorded with every stamp: frame set at 16 ms, observation 18, inference 19..21, published 24,
    received by the robot 26, first step applied at 40 (and a second chunk 10 ms later all through)."""
    a, b = T0, T0 + 500 * MS
    return [
        _frames(a, a + 16 * MS), _timed_chunk(a, (17, 18, 19, 21, 24)),
        _applied(a, a + 40 * MS, received_ns=a + 26 * MS), _applied(a, a + 48 * MS, received_ns=a + 26 * MS),
        _frames(b, b + 16 * MS), _timed_chunk(b, (5, 28, 29, 31, 34)),
        _applied(b, b + 72 * MS, received_ns=b + 36 * MS),
    ]  # fmt: skip


def episode() -> list[Message]:
    """Two chunks: one on time (its first step applied at 40 ms), one late (72 ms: its first step lost); one
    chunk without its frame set, one never applied."""
    a, b, c, d = T0, T0 + 500 * MS, T0 + 1000 * MS, T0 + 1500 * MS
    return [
        _frames(a, a + 16 * MS), _chunk(a, a + 24 * MS),
        _applied(None, a + 32 * MS), _applied(a, a + 40 * MS), _applied(a, a + 48 * MS),
        _frames(b, b + 8 * MS), _chunk(b, b + 64 * MS), _applied(b, b + 72 * MS),
        _chunk(c, c + 20 * MS), _applied(c, c + 40 * MS),  # no frame set recorded
        _frames(d, d + 8 * MS), _chunk(d, d + 12 * MS),  # never applied
        _applied(d, d + 40 * MS, ControlMode.HOLD),  # not in chunk mode: not an application
    ]  # fmt: skip


def test_stages_of_each_chunk() -> None:
    report = chains(episode())
    assert (report.chunks, len(report.chains), report.no_frameset, report.never_applied) == (4, 2, 1, 1)
    on_time, late = report.chains
    assert on_time.stages_ms == pytest.approx(
        {"capture_to_frameset": 16, "frameset_to_chunk": 8, "chunk_to_applied": 16, "total": 40}
    )
    assert late.stages_ms == pytest.approx(
        {"capture_to_frameset": 8, "frameset_to_chunk": 56, "chunk_to_applied": 8, "total": 72}
    )
    assert not on_time.lost_first_step and late.lost_first_step
    assert on_time.first_due_ms == pytest.approx(33.333333) and on_time.step_ms == pytest.approx(33.333333)
    stats = report.stats()
    assert stats["total"]["p50"] in (40, 72) and stats["total"]["mean"] == pytest.approx(56)
    lines = table(report)
    assert lines[0].startswith("4 chunks, 2 followed") and "1 without their frame set" in lines[0]
    assert "| capture -> first step applied | " in "\n".join(lines)
    assert lines[-1].endswith("1 of 2 chunks lost their first step (they reached the robot after its time)")


def test_the_policy_and_robot_stamps_split_the_middle_stages() -> None:
    report = chains(timed_episode())
    first, second = report.chains
    assert first.stages_ms == pytest.approx({
        "capture_to_frameset": 16, "frameset_to_chunk": 8, "chunk_to_applied": 16, "total": 40,
        "frameset_to_observation": 2, "observation_to_inference": 1, "inference": 2, "inference_to_chunk": 3,
        "chunk_to_received": 2, "received_to_applied": 14,
    })  # fmt: skip
    assert second.request_ns == T0 + 505 * MS and second.stages_ms[
        "frameset_to_observation"
    ] == pytest.approx(12)
    for chain in report.chains:  # the detail stages add up to the stage they split
        ms = chain.stages_ms
        for coarse in ("frameset_to_chunk", "chunk_to_applied"):
            assert sum(ms[d] for d, parent in DETAIL_STAGES.items() if parent == coarse) == pytest.approx(
                ms[coarse]
            )
    text = "\n".join(table(report))
    assert "| ↳ inference | 2.0 |" in text and "| ↳ chunk published -> received by the robot | 2.0 |" in text
    untimed = chains(episode())  # a recording from before the stamps: the coarse stages only, no detail rows
    assert set(untimed.stats()) == {"capture_to_frameset", "frameset_to_chunk", "chunk_to_applied", "total"}
    assert "↳" not in "\n".join(table(untimed))


@pytest.mark.parametrize("stamped", [False, True], ids=["coarse", "stamped"])
def test_the_command_reads_a_recording_prints_json_and_draws_the_timeline(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], stamped: bool
) -> None:
    path = tmp_path / "ep.mcap"
    keys = {FrameSet: "vlacell/c/camera/frames", ActionChunk: "vlacell/c/policy/actions"}
    messages = timed_episode() if stamped else episode()
    write_episode(path, [(keys.get(type(m), "vlacell/c/robot/state"), m) for m in messages])
    assert mcap_cmd.main(["latency", str(path), "--json"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["followed"] == 2 and figures["lost_first_step"] == 1
    assert figures["stages_ms"]["capture_to_frameset"]["mean"] == pytest.approx(16 if stamped else 12)
    assert ("inference" in figures["stages_ms"]) is stamped
    if stamped:
        assert figures["stages_ms"]["chunk_to_received"]["mean"] == pytest.approx(2)
        assert figures["chains"][0]["received_ns"] == T0 + 26 * MS
    png = tmp_path / "chain.png"
    assert mcap_cmd.main(["latency", str(path), "--png", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and "timeline:" in capsys.readouterr().out


def test_a_recording_without_chunks_is_status_1(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "quiet.mcap"
    write_episode(path, [("vlacell/c/robot/state", robot_state())])
    assert mcap_cmd.main(["latency", str(path)]) == 1
    assert "no chunk" in capsys.readouterr().err
    assert mcap_cmd.main(["latency", str(tmp_path / "missing.mcap")]) == 2
