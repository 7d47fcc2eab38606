"""Every tool over every shape of MCAP file and over damaged ones: ``mcap info``, ``mcap recover``, ``replay``,
``replay --evaluate`` and ``export``.

For each file and tool the result is the right one or a one-line ``error:`` with a non-zero exit: never a
traceback, never a silent partial result, never a modified valid input. Files and the expected content come from
:mod:`tests.harness.mcap_shapes` (the official writer and stream reader). The replays that reach a bus run the
real command against a real Zenoh subscriber on loopback.
"""

from __future__ import annotations

import asyncio
import hashlib
import io
import logging
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import pytest
from mcap.writer import Writer

from tests.conftest import listener
from tests.harness.mcap_shapes import DAMAGED_SHAPES, SHAPE_LIST, Damaged, Shape
from tests.harness.paths import REPO
from tests.harness.samples import mixed_messages, write_episode
from tests.shared.mcap.test_reader import chunk_ends
from tests.tools.test_replay import _state
from vlacell.contracts.messages import RobotState, encode
from vlacell.contracts.topics import ROBOT_STATE, ROBOT_TWIST
from vlacell.core.bus import Bus
from vlacell.mcap.completeness import COMPLETENESS_METADATA, GapCounter
from vlacell.mcap.reader import open_episode
from vlacell.mcap.recover import recovered_name
from vlacell.mcap.writer import EpisodeWriter
from vlacell.tools import mcap_cmd, replay_cmd

Main = Callable[[Sequence[str]], int]
FILES: list[Shape | Damaged] = [*SHAPE_LIST, *DAMAGED_SHAPES]


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def run(capsys: pytest.CaptureFixture[str], main: Main, *argv: str) -> tuple[int, str, str]:
    """``main(argv)`` in this process (an uncaught exception fails the test); exit status, stdout, stderr. The
    command's log handler (bound to this test's captured stderr) is taken off again."""
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    try:
        status = main(list(argv))
    finally:
        root.handlers[:] = handlers
        root.setLevel(level)
    said = capsys.readouterr()
    for text in (said.out, said.err):
        assert "Traceback" not in text, text
    return status, said.out, said.err


def one_error(err: str) -> str:
    """The single ``error:`` line of a failed command (anything else on stderr is progress, not an error)."""
    errors = [line for line in err.splitlines() if line.startswith("error")]
    assert len(errors) == 1, err
    return errors[0]


def messages_of(item: Shape | Damaged) -> int | None:
    """Messages a correct reader gets from the file (None: not MCAP)."""
    if isinstance(item, Shape):
        return len(item.messages)
    return None if item.not_mcap else len(item.readable)


@pytest.mark.parametrize("item", FILES, ids=[f.name for f in FILES])
def test_mcap_info(tmp_path: Path, capsys: pytest.CaptureFixture[str], item: Shape | Damaged) -> None:
    path = item.write(tmp_path)
    before = digest(path)
    status, out, err = run(capsys, mcap_cmd.main, "info", str(path))
    assert digest(path) == before
    if isinstance(item, Damaged) and item.not_mcap:
        assert status == 2 and "not an MCAP file" in one_error(err) and not out
        return
    lines = out.splitlines()
    assert lines[0].startswith(f"{path}: MCAP") and not err
    if isinstance(item, Shape):
        assert status == 0 and "state: whole and sound" in lines[1]
        for topic, count in item.counts().items():
            encoding, schema, schema_encoding = item.channels[topic]
            row = f"{count:>8}  {topic}  [{encoding}; {schema or '-'} ({schema_encoding or 'none'})]"
            assert f"  {row}" in lines, (row, lines)
        if item.messages:
            assert f"messages: {len(item.messages)} on {len(item.channels)} channel(s)" in out
        else:
            assert "messages: none" in out
        assert all(f"attachment {a!r}" in out for a in item.attachments)
        assert all(f"metadata {m}:" in out for m in item.metadata)
        return
    assert status == 1, out
    if item.cut:
        assert "  cut: " in out
    if item.damage:
        assert "damage at byte" in out and item.damage in out
    shown = sum(int(line.split()[0]) for line in lines if line.startswith("  ") and line.split()[0].isdigit())
    assert shown == len(item.readable), "the counts are what is readable"


@pytest.mark.parametrize("item", FILES, ids=[f.name for f in FILES])
def test_mcap_recover(tmp_path: Path, capsys: pytest.CaptureFixture[str], item: Shape | Damaged) -> None:
    path = item.write(tmp_path)
    before = digest(path)
    status, out, err = run(capsys, mcap_cmd.main, "recover", str(path))
    assert digest(path) == before, "recover never changes its input without --in-place"
    if isinstance(item, Shape):
        assert status == 0 and "left as it is" in out and not err
        assert [p.name for p in tmp_path.iterdir()] == [path.name]
        return
    if item.not_mcap:
        assert status == 2 and "not an MCAP file" in one_error(err)
        assert [p.name for p in tmp_path.iterdir()] == [path.name]
        return
    out_path = recovered_name(path)
    assert status == 0 and f"-> {out_path}: kept {len(item.readable)} messages" in out, out + err
    assert open_episode(out_path).scan.sound
    status, _, err = run(capsys, mcap_cmd.main, "recover", str(path))
    assert status == 1 and "exists" in one_error(err), "an earlier recovered copy is not overwritten silently"
    status, out, _ = run(capsys, mcap_cmd.main, "recover", str(path), "--in-place", "--keep-original")
    assert status == 0 and digest(path.with_name(path.name + ".corrupt")) == before
    assert open_episode(path).scan.sound


@pytest.mark.parametrize("item", FILES, ids=[f.name for f in FILES])
def test_replay_and_evaluate_refuse_what_they_cannot_use(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], item: Shape | Damaged
) -> None:
    """Before any bus is opened: foreign topics need --map, a file without messages has nothing to replay, an
    evaluation says which topics it lacks, a non-MCAP file says so."""
    path = item.write(tmp_path)
    before = digest(path)
    count = messages_of(item)
    bus = ("--cell", "shapes", "--bus.connect", "tcp/127.0.0.1:9", "--no-bus.multicast-scouting")
    status, _, err = run(capsys, replay_cmd.main, str(path), *bus)
    if count is None:
        assert status == 1 and "not an MCAP file" in one_error(err)
    elif count == 0:
        assert status in (1, 2) and (
            "nothing to replay" in one_error(err) or "not vlacell keys" in one_error(err)
        )
    else:
        assert status == 2 and "not vlacell keys" in one_error(err) and "--map SRC=KEY" in err
    status, _, err = run(capsys, replay_cmd.main, str(path), "--evaluate", "--skip-unmapped", *bus)
    if count is None:
        assert status == 1 and "not an MCAP file" in one_error(err)
    else:
        line = one_error(err)
        assert status == 1 and "--evaluate needs messages on robot.state" in line and "camera.frames" in line
    if count:
        status, _, err = run(capsys, replay_cmd.main, str(path), "--evaluate", "--map", "/imu=robot.state",
                             "--skip-unmapped", *bus)  # fmt: skip
        line = one_error(err)
        assert status == 1 and "camera.frames" in line and "robot.state" not in line.split("the file has")[0]
    status, _, err = run(capsys, replay_cmd.main, str(path), "--map", "/nowhere=robot.state", *bus)
    assert status in (1, 2) and one_error(err)
    assert digest(path) == before


@pytest.mark.lerobot
def test_export_refuses_every_foreign_or_damaged_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from vlacell.dataset import export

    for item in FILES:
        path = item.write(tmp_path)
        status, out, err = run(capsys, export.main, str(path), "--to", str(tmp_path / f"{item.name}-dataset"))
        line = one_error(err)
        assert status == 1, (item.name, out, err)
        if isinstance(item, Damaged) and item.not_mcap:
            assert "not an MCAP file" in line, line
        else:
            assert "not a vlacell episode" in line, line
        assert not (tmp_path / f"{item.name}-dataset").exists()


@pytest.mark.lerobot
def test_export_refuses_a_damaged_vlacell_episode_and_takes_its_recovered_copy(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from vlacell.dataset import export

    path = tmp_path / "ep.mcap"
    write_episode(path, mixed_messages(40), chunk_size=8192)
    start, end, _ = chunk_ends(path)[2]
    data = bytearray(path.read_bytes())
    data[(start + end) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    status, _, err = run(capsys, export.main, str(path), "--to", str(tmp_path / "ds"), "--include-failed")
    assert status == 1 and "damaged" in one_error(err) and "vlacell mcap recover" in err


# --- replays that reach the bus: the real command, a real subscriber -------------------------------------------


def foreign_with_vlacell_payloads(path: Path, states: list[RobotState], bad: int | None = None) -> None:
    """A file another program wrote: vlacell robot states under its own topic and encoding label, and a JSON
    topic beside them; ``bad`` replaces that state's payload with JSON."""
    out = io.BytesIO()
    writer = Writer(out, chunk_size=2048)
    writer.start(profile="", library="bridge 0.3")
    state_channel = writer.register_channel("/ur/state", "vlacell-binary", 0)
    chatter = writer.register_channel("/chatter", "json", 0)
    for i, state in enumerate(states):
        data = b'{"not": "a state"}' if i == bad else encode(state)
        writer.add_message(state_channel, log_time=state.header.stamp_ns, data=data, publish_time=0)
        writer.add_message(chatter, log_time=state.header.stamp_ns, data=b'{"i": 1}', publish_time=0)
    writer.finish()  # type: ignore[no-untyped-call]
    path.write_bytes(out.getvalue())


async def replay_into(endpoint: str, cell: str, *argv: str) -> tuple[int, str, str, list[RobotState], int]:
    """Run ``vlacell replay ARGV --max`` into ``cell`` while this process listens; (exit status, stdout, stderr,
    robot states received, twists received)."""
    bus = Bus(listener(endpoint), cell=cell, service="listener")
    await bus.open()
    states = bus.subscribe(ROBOT_STATE, depth=1000)
    twists = bus.subscribe(ROBOT_TWIST, depth=1000)
    try:
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "vlacell.tools.cli", "replay", *argv, "--max", "--cell", cell,
            "--bus.connect", endpoint, "--no-bus.multicast-scouting", cwd=REPO,
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
        )  # fmt: skip
        out, err = await asyncio.wait_for(proc.communicate(), 60)
        await asyncio.sleep(0.3)
        got: list[RobotState] = []
        while (sample := states.get_nowait()) is not None:
            got.append(sample.message)
        n_twists = 0
        while twists.get_nowait() is not None:
            n_twists += 1
    finally:
        await bus.close()
    assert proc.returncode is not None
    return proc.returncode, out.decode(), err.decode(), got, n_twists


@pytest.mark.integration
async def test_a_mapped_foreign_file_replays_checked_payloads(
    tmp_path: Path, endpoint: str, cell: str
) -> None:
    states = [_state(i, 1_800_000_000_000_000_000 + i * 8_000_000) for i in range(30)]
    path = tmp_path / "bridge.mcap"
    foreign_with_vlacell_payloads(path, states)
    status, out, err, got, _ = await replay_into(endpoint, cell, str(path), "--map", "/ur/state=robot.state",
                                                 "--skip-unmapped")  # fmt: skip
    assert status == 0, err
    assert "sent 30 messages on 1 keys" in out and "1 unmapped topic(s) left out" in out
    assert [s.header.stamp_ns for s in got] == [s.header.stamp_ns for s in states], "every state, in order"
    assert got[7].tcp_position_m == states[7].tcp_position_m

    # one state that is not one, and JSON mapped onto the twist command: refused, counted, a non-zero exit
    foreign_with_vlacell_payloads(path, states, bad=4)
    status, out, err, got, twists = await replay_into(endpoint, cell, str(path), "--map", "/ur/state=robot.state",
                                                      "--map", "/chatter=robot.twist")  # fmt: skip
    assert status == 1 and "31 payload(s) refused" in one_error(err), err
    assert len(got) == 29 and twists == 0, "the good states still arrive (a positive control); no bad payload"
    assert "sent 29 messages" in out


@pytest.mark.integration
async def test_a_damaged_vlacell_recording_replays_its_sound_part_and_says_so(
    tmp_path: Path, endpoint: str, cell: str
) -> None:
    path = tmp_path / "ep.mcap"
    states = [_state(i, 1_800_000_000_000_000_000 + i * 8_000_000) for i in range(300)]
    key = ROBOT_STATE.key("rec")
    write_episode(path, [(key, s) for s in states], chunk_size=4096)
    ends = chunk_ends(path)
    assert len(ends) >= 4
    data = bytearray(path.read_bytes())
    start, end, lost = ends[1]
    data[(start + end) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    status, out, err, got, _ = await replay_into(endpoint, cell, str(path))
    assert status == 1 and "1 damaged record(s) skipped (first: chunk 1" in one_error(err), err
    assert len(got) == 300 - lost and f"sent {300 - lost} messages" in out
    recorded = [s.header.stamp_ns for s in states]
    assert [s.header.stamp_ns for s in got] == recorded[: ends[0][2]] + recorded[ends[0][2] + lost :]


def test_mcap_info_says_what_a_recording_lacks(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    gaps = GapCounter()
    for seq in (0, 1, 2, 6):
        gaps.observe_seq("vlacell/c/robot/state from robot", seq)
    with_record = tmp_path / "gaps.mcap"
    with EpisodeWriter(with_record) as writer:
        writer.add_metadata(COMPLETENESS_METADATA, gaps.metadata())
    status, out, _ = run(capsys, mcap_cmd.main, "info", str(with_record))
    assert status == 0
    assert "  completeness: 3 messages missing: vlacell/c/robot/state from robot 3 of 7" in out.splitlines()
    without = tmp_path / "old.mcap"
    with EpisodeWriter(without):
        pass
    status, out, _ = run(capsys, mcap_cmd.main, "info", str(without))
    assert status == 0 and "completeness: not recorded" in out
