"""Episode files as mcap and Foxglove see them; the flush bound; disk errors."""

from __future__ import annotations

import errno
import io
import json
import struct
from pathlib import Path
from typing import Any

import pytest
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory

from tests.harness.samples import KEY, T0, frame_set, robot_state, samples, write_episode
from vlacell.contracts.messages import encode, encoding_of
from vlacell.mcap import writer as writer_module
from vlacell.mcap.reader import open_episode
from vlacell.mcap.writer import EpisodeWriter, WriteError

FS = frame_set()
STATE = robot_state()


def read_all(path: Path) -> tuple[Any, list[tuple[Any, Any, Any]], dict[str, dict[str, str]]]:
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = list(reader.iter_messages())
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    return summary, messages, metadata


def test_the_file_is_what_mcap_and_foxglove_expect(tmp_path: Path) -> None:
    path = tmp_path / "ep.mcap"
    times = write_episode(
        path,
        [
            (f"{KEY}/frames", FS),
            (f"{KEY}/state", STATE),
            (f"{KEY}/other", (b"\x01\x02", "text/plain")),
            *[(f"{KEY}/{i}", m) for i, m in enumerate(samples().values())],
        ],
    )
    summary, messages, metadata = read_all(path)
    assert summary is not None and summary.statistics is not None
    assert summary.chunk_indexes and all(c.compression == "zstd" for c in summary.chunk_indexes)
    assert metadata["vlacell.episode"] == {"id": "ep-0001", "task": "stack"}
    assert metadata["vlacell.outcome"]["outcome"] == "success"
    by_topic: dict[str, list[tuple[Any, Any, Any]]] = {}
    for item in messages:
        by_topic.setdefault(item[1].topic, []).append(item)

    # JSON channels: every payload parses and fits its schema; schema is jsonschema named after the message
    try:
        import jsonschema  # type: ignore[import-untyped]
    except ImportError:
        jsonschema = None
    for schema, channel, message in messages:
        if channel.message_encoding == "json":
            assert schema.encoding == "jsonschema" and json.loads(schema.data)["type"] == "object"
            assert schema.name == channel.metadata["vlacell.schema"]
            body = json.loads(message.data)
            if jsonschema is not None:
                jsonschema.validate(body, json.loads(schema.data))

    # images: decoded with the file's own descriptors (as Foxglove does) and with the foxglove classes
    (top,) = by_topic[f"{KEY}/frames/image/top"]
    (wrist,) = by_topic[f"{KEY}/frames/image/wrist"]
    assert (top[0].name, top[0].encoding, top[1].message_encoding) == (
        "foxglove.CompressedImage",
        "protobuf",
        "protobuf",
    )
    assert wrist[0].name == "foxglove.RawImage"
    factory = DecoderFactory()
    for schema, channel, message in (top, wrist):
        decoder = factory.decoder_for(channel.message_encoding, schema)
        assert decoder is not None and decoder(message.data).frame_id == channel.topic.rsplit("/", 1)[1]
    jpeg = CompressedImage.FromString(top[2].data)
    assert (jpeg.format, jpeg.frame_id, jpeg.data) == ("jpeg", "top", FS.frames[0].jpeg)
    assert jpeg.timestamp.ToNanoseconds() == FS.frames[0].header.stamp_ns
    raw = RawImage.FromString(wrist[2].data)
    pixels = FS.frames[1].pixels
    assert pixels is not None
    assert (raw.encoding, raw.width, raw.height, raw.step) == ("rgb8", 32, 24, 96)
    assert raw.data == pixels.tobytes()
    assert top[2].log_time == times[0] and top[2].publish_time == FS.frames[0].header.stamp_ns

    # robot state views
    (tf,) = by_topic[f"{KEY}/state/tf"]
    (pose,) = by_topic[f"{KEY}/state/tcp_pose"]
    (joints,) = by_topic[f"{KEY}/state/joints"]
    assert [x[0].name for x in (tf, pose, joints)] == [
        "foxglove.FrameTransforms",
        "foxglove.PoseInFrame",
        "foxglove.JointStates",
    ]
    assert all(
        x[1].metadata == {"vlacell.role": "view", "vlacell.key": f"{KEY}/state"} for x in (tf, pose, joints)
    )
    (transform,) = FrameTransforms.FromString(tf[2].data).transforms
    assert (transform.parent_frame_id, transform.child_frame_id) == ("base", "tcp")
    assert (transform.translation.x, transform.translation.y, transform.translation.z) == STATE.tcp_position_m
    assert (transform.rotation.x, transform.rotation.y, transform.rotation.z, transform.rotation.w) == (
        STATE.tcp_orientation_xyzw
    )
    assert transform.timestamp.ToNanoseconds() == STATE.header.stamp_ns
    in_frame = PoseInFrame.FromString(pose[2].data)
    assert in_frame.frame_id == "base" and in_frame.pose.orientation.y == 1.0
    states = JointStates.FromString(joints[2].data).joints
    assert [j.name for j in states] == [
        "shoulder_pan",
        "shoulder_lift",
        "elbow",
        "wrist_1",
        "wrist_2",
        "wrist_3",
        "gripper",
    ]
    assert tuple(j.position for j in states[:6]) == STATE.joint_positions_rad
    assert tuple(j.velocity for j in states[:6]) == STATE.joint_velocities_radps
    assert states[6].position == STATE.gripper_position_m and not states[6].HasField("velocity")

    # primary: sequence = header.seq, publish = stamp, log = receive time; raw: publish = log
    (state,) = by_topic[f"{KEY}/state"]
    assert (state[2].sequence, state[2].publish_time, state[2].log_time) == (
        11,
        STATE.header.stamp_ns,
        times[1],
    )
    (other,) = by_topic[f"{KEY}/other"]
    assert other[0] is None and other[1].message_encoding == "text/plain"
    assert other[1].metadata["vlacell.role"] == "raw"
    assert (other[2].data, other[2].publish_time, other[2].log_time) == (b"\x01\x02", times[2], times[2])


def test_counts_and_sizes(tmp_path: Path) -> None:
    with EpisodeWriter(tmp_path / "ep.mcap") as writer:
        for i in range(3):
            writer.write(f"{KEY}/frames", encode(FS), encoding_of(type(FS)), T0 + i)
        writer.write(f"{KEY}/junk", b"junk", "application/x-vlacell;vlacell.camera.FrameSet/1", T0 + 3)
        assert writer.counts == {f"{KEY}/frames": 3, f"{KEY}/junk": 1}
        assert writer.raw_count == 1 and writer.record_count == 3 * 3 + 1
        assert writer.last_log_time_ns == T0 + 3
    assert writer.closed and writer.bytes_written == (tmp_path / "ep.mcap").stat().st_size
    writer.close()  # idempotent
    with pytest.raises(ValueError, match="closed"):
        writer.write(KEY, b"", "", T0)
    assert open_episode(tmp_path / "ep.mcap").topics() == {f"{KEY}/frames": 3, f"{KEY}/junk": 1}


def stream_messages(data: bytes) -> list[McapMessage]:
    """The messages mcap's stream reader gets out of ``data`` before it runs out of bytes."""
    found = []
    try:
        for record in StreamReader(io.BytesIO(data)).records:
            if isinstance(record, McapMessage):
                found.append(record)
    except (EndOfFile, struct.error):
        pass
    return found


def test_at_most_one_flush_interval_is_at_risk(tmp_path: Path) -> None:
    now = [0]
    path = tmp_path / "ep.mcap"
    writer = EpisodeWriter(path, chunk_size=1 << 30, flush_interval_ms=500, clock=lambda: now[0])
    state = encode(STATE)
    flushed_at = []
    for i in range(23):  # one message every 100 ms for 2.3 s
        now[0] = i * 100_000_000
        size = path.stat().st_size
        writer.write(f"{KEY}/state", state, encoding_of(type(STATE)), T0 + now[0])
        if path.stat().st_size > size:
            flushed_at.append(i)
    assert flushed_at == [5, 10, 15, 20]
    on_disk = stream_messages(path.read_bytes())  # a copy of the bytes, the writer still open
    primaries = [m for m in on_disk if m.data.startswith(b"{")]  # the JSON ones; views are protobuf
    assert len(primaries) == 21  # messages 0..20; 21 and 22 are in the open chunk
    assert max(m.log_time for m in on_disk) == T0 + 20 * 100_000_000
    episode = open_episode(path)
    assert episode.truncated and episode.topics() == {f"{KEY}/state": 21}
    # nothing new: no flush; a quiet spell after new messages: flush_if_due writes them
    assert not writer.flush_if_due()
    now[0] += 600_000_000
    assert writer.flush_if_due()
    assert not writer.flush_if_due()
    assert open_episode(path).topics() == {f"{KEY}/state": 23}
    writer.close()
    assert not open_episode(path).truncated


def test_an_existing_file_is_never_overwritten(tmp_path: Path) -> None:
    path = tmp_path / "ep.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(WriteError) as info:
        EpisodeWriter(path)
    assert info.value.errno == errno.EEXIST and str(path) in str(info.value)
    assert path.read_bytes() == b"precious"


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_a_full_disk_raises_write_error_at_once() -> None:
    with pytest.raises(WriteError) as info:
        EpisodeWriter(Path("/dev/full"), overwrite=True)
    assert info.value.errno == errno.ENOSPC


class FillingFile(io.BytesIO):
    """A file that fails with ENOSPC once it holds ``limit`` bytes."""

    def __init__(self, limit: int) -> None:
        super().__init__()
        self.limit = limit

    def write(self, data: Any) -> int:
        if self.tell() + len(data) > self.limit:
            raise OSError(errno.ENOSPC, "No space left on device")
        return super().write(data)


def test_a_disk_error_mid_episode_stops_the_writer(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    disk = FillingFile(limit=20_000)
    monkeypatch.setattr(writer_module, "open", lambda *_args: disk, raising=False)
    writer = EpisodeWriter(tmp_path / "ep.mcap", chunk_size=4096)

    def write_until_full() -> None:
        for i in range(100):
            writer.write(f"{KEY}/frames", encode(FS), encoding_of(type(FS)), T0 + i)

    with pytest.raises(WriteError) as info:
        write_until_full()
    assert info.value.errno == errno.ENOSPC and "ep.mcap" in str(info.value)
    with pytest.raises(WriteError, match="earlier error"):
        writer.write(f"{KEY}/frames", encode(FS), encoding_of(type(FS)), T0)
    writer.close()  # closes the file without trying to finish it
    assert disk.closed
