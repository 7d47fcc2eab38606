"""The recorder service in this process on the in-memory network: the episode API, what lands in the file, errors."""

from __future__ import annotations

import asyncio
import contextlib
import errno
import io
import json
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from mcap.reader import make_reader

from tests.harness.inproc import in_process
from tests.harness.samples import frame_set, robot_state
from vlacell.contracts.messages import EpisodeEvent, EpisodeEventKind, Message, encode, encoding_of
from vlacell.contracts.scenario import RandomScenario, ScenarioRequest
from vlacell.contracts.topics import CAMERA_FRAMES, EPISODE_EVENTS, POLICY_ACTIONS, ROBOT_STATE, TOPICS
from vlacell.core.bus import Bus, RawPublisher
from vlacell.mcap.completeness import COMPLETENESS_METADATA, from_metadata
from vlacell.mcap.reader import open_episode
from vlacell.mcap.writer import EpisodeWriter, WriteError
from vlacell.recorder.api import make_router
from vlacell.recorder.service import RecorderService
from vlacell.recorder.settings import RecorderSettings

pytestmark = [pytest.mark.timeout(120)]


def wire(message: Message) -> tuple[bytes, str]:
    """A message as it crosses the bus: payload and encoding."""
    return encode(message), encoding_of(type(message))


@dataclass
class Harness:
    bus: Bus
    service: RecorderService
    client: httpx.AsyncClient
    events: Any
    raw: dict[str, RawPublisher]
    cell: str


@contextlib.asynccontextmanager
async def make_harness(settings: RecorderSettings) -> AsyncIterator[Harness]:
    service = RecorderService(settings)
    async with in_process(service, settings, make_router(service)) as cell:
        bus = cell.bus
        events = bus.subscribe(EPISODE_EVENTS, depth=16)
        raw = {
            "state": bus.raw_publisher(ROBOT_STATE.key(settings.cell)),
            "frames": bus.raw_publisher(CAMERA_FRAMES.key(settings.cell)),
            "junk": bus.raw_publisher(POLICY_ACTIONS.key(settings.cell)),
        }
        yield Harness(bus, service, cell.client, events, raw, settings.cell)


def recorder_settings(cell: str, directory: Path, **overrides: object) -> RecorderSettings:
    values: dict[str, object] = {"tail_ms": 100, "flush_interval_ms": 100, **overrides}
    return RecorderSettings(cell=cell, http_port=0, recordings_dir=directory, **values)  # type: ignore[arg-type]


@pytest.fixture
async def harness(cell: str, tmp_path: Path) -> AsyncIterator[Harness]:
    async with make_harness(recorder_settings(cell, tmp_path / "rec")) as h:
        yield h


async def test_an_episode_over_http_records_every_topic(harness: Harness) -> None:
    client = harness.client
    response = await client.post("/episodes", json={"task": "pick the green cube", "tags": ["demo"],
                                                    "scenario": {"random": {"seed": 4}}})  # fmt: skip
    assert response.status_code == 201, response.text
    episode = response.json()
    assert episode["status"] == "recording" and episode["id"].startswith("ep-")
    started = (await asyncio.wait_for(harness.events.get(), 5)).message
    assert started.kind is EpisodeEventKind.STARTED and started.task == "pick the green cube"
    assert started.scenario == ScenarioRequest(random=RandomScenario(seed=4))
    for i in range(10):
        harness.raw["state"].put(*wire(robot_state(seq=i, stamp_ns=1_000 + i)))
    harness.raw["frames"].put(*wire(frame_set()))
    harness.raw["junk"].put(b"\x00not a message", "application/x-vlacell;vlacell.policy.ActionChunk/1")
    recording = harness.service.recording
    assert recording is not None
    for _ in range(500):  # every put above is already in the writer's queue: let the writer thread drain it
        if recording.queued == 0:
            break
        await asyncio.sleep(0.01)
    live = (await client.get(f"/episodes/{episode['id']}")).json()
    assert live["status"] == "recording"
    assert (await client.get(f"/episodes/{episode['id']}/mcap")).status_code == 409
    response = await client.post(
        f"/episodes/{episode['id']}/stop", json={"outcome": "success", "notes": "ok"}
    )
    assert response.status_code == 200, response.text
    done = response.json()
    stopped = (await asyncio.wait_for(harness.events.get(), 5)).message
    assert stopped.kind is EpisodeEventKind.STOPPED and stopped.outcome == "success"
    assert done["status"] == "finished" and done["outcome"] == "success" and done["duration_s"] > 0
    keys = {
        name: TOPICS[name].key(harness.cell) for name in ("robot.state", "camera.frames", "episode.events")
    }
    assert done["messages"][keys["robot.state"]] == 10
    assert done["messages"][keys["camera.frames"]] == 1
    assert done["messages"][keys["episode.events"]] == 2  # its own start and stop events
    assert done["raw"] == 1 and done["dropped"] == 0 and done["file_size_bytes"] > 0
    assert done["missing"] == 0, "ten consecutive sequence numbers: nothing lacking"
    listing = (await client.get("/episodes")).json()
    assert listing["running"] is None and [e["id"] for e in listing["episodes"]] == [episode["id"]]

    download = await client.get(f"/episodes/{episode['id']}/mcap")
    assert download.status_code == 200
    reader = make_reader(io.BytesIO(download.content))
    summary = reader.get_summary()
    assert summary is not None
    schemas = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values() if c.schema_id}
    assert schemas[keys["robot.state"]] == "vlacell.robot.RobotState"
    assert schemas[keys["robot.state"] + "/tf"] == "foxglove.FrameTransforms"
    assert schemas[keys["robot.state"] + "/joints"] == "foxglove.JointStates"
    assert schemas[keys["camera.frames"] + "/image/top"] == "foxglove.CompressedImage"
    assert schemas[keys["camera.frames"] + "/image/wrist"] == "foxglove.RawImage"
    decoded: dict[str, Any] = {}
    for _schema, channel, message in reader.iter_messages():
        if channel.topic.endswith("/image/top"):
            decoded["image"] = CompressedImage.FromString(message.data)
        elif channel.topic.endswith("/tf"):
            decoded["tf"] = FrameTransforms.FromString(message.data)
        elif channel.topic.endswith("/joints"):
            decoded["joints"] = JointStates.FromString(message.data)
        elif channel.topic == keys["robot.state"]:
            assert message.publish_time == json.loads(message.data)["header"]["stamp_ns"]
            assert message.log_time > message.publish_time  # receive time (wall) vs the sample's own stamp
    assert decoded["image"].format == "jpeg" and decoded["image"].data.startswith(b"\xff\xd8")
    assert decoded["tf"].transforms[0].parent_frame_id == "base"
    assert len(decoded["joints"].joints) == 7
    metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    assert metadata["vlacell.episode"]["task"] == "pick the green cube"
    assert json.loads(metadata["vlacell.episode"]["tags"]) == ["demo"]
    assert "vlacell" in json.loads(metadata["vlacell.episode"]["versions"])
    assert metadata["vlacell.outcome"]["outcome"] == "success"
    completeness = from_metadata(metadata[COMPLETENESS_METADATA])
    assert completeness.missing == 0 and completeness.unreadable == 1  # the junk payload
    assert completeness.streams[f"{keys['robot.state']} from robot"].received == 10


async def test_gaps_in_each_publisher_s_sequence_are_counted_and_recorded(harness: Harness) -> None:
    """What Zenoh dropped before the recorder (DROP congestion) shows as skipped sequence numbers: the file and the
    episode say how many messages each publisher's stream lacks; a restarted publisher is not a gap."""
    response = await harness.client.post("/episodes", json={"task": "gaps"})
    episode = response.json()
    await asyncio.wait_for(harness.events.get(), 5)
    for i in [0, 1, 2, 5, 6, 8, 9, 0, 1]:  # 3, 4 and 7 lost; then the robot service restarted
        harness.raw["state"].put(*wire(robot_state(seq=i, stamp_ns=1_000 + i)))
    for i in [0, 5, 5]:  # 1-4 lost, one duplicate
        harness.raw["frames"].put(*wire(frame_set(seq=i)))
    done = (await harness.client.post(f"/episodes/{episode['id']}/stop", json={"outcome": "failure"})).json()
    assert done["missing"] == 3 + 4, done
    path = harness.service.store.mcap_path(episode["id"])
    reader = make_reader(io.BytesIO(path.read_bytes()))
    record = {m.name: dict(m.metadata) for m in reader.iter_metadata()}[COMPLETENESS_METADATA]
    completeness = from_metadata(record)
    state = completeness.streams[f"{ROBOT_STATE.key(harness.cell)} from robot"]
    frames = completeness.streams[f"{CAMERA_FRAMES.key(harness.cell)} from camera"]
    assert (state.received, state.missing, state.restarts, state.duplicates) == (9, 3, 1, 0)
    assert (frames.received, frames.missing, frames.restarts, frames.duplicates) == (3, 4, 0, 1)
    assert completeness.missing == 7
    assert completeness.summary().startswith(
        f"7 messages missing: {CAMERA_FRAMES.key(harness.cell)} from camera 4 of 7"
    )
    assert open_episode(path).metadata[COMPLETENESS_METADATA] == record, "the reader sees the same record"


async def test_api_errors_are_404_409_422(harness: Harness) -> None:
    client = harness.client
    for method, path, body in (("GET", "/episodes/nope", None), ("GET", "/episodes/nope/mcap", None),
                               ("POST", "/episodes/nope/stop", {"outcome": "success"})):  # fmt: skip
        assert (await client.request(method, path, json=body)).status_code == 404, path
    bad_bodies: list[dict[str, Any]] = [
        {},
        {"task": ""},
        {"task": "x", "colour": "red"},
        {"task": "x", "tags": [""]},
        {"task": "x", "scenario": {"random": {"seed": -1}}},
        {"task": "x", "scenario": {"random": 3}},
    ]
    for body in bad_bodies:
        response = await client.post("/episodes", json=body)
        assert response.status_code == 422, (body, response.text)
        assert response.json()["detail"]
    first = (await client.post("/episodes", json={"task": "one"})).json()
    second = await client.post("/episodes", json={"task": "two"})
    assert second.status_code == 409 and second.json()["running_id"] == first["id"]
    bad_stop = await client.post(f"/episodes/{first['id']}/stop", json={"outcome": "crashed"})
    assert bad_stop.status_code == 422
    assert (
        await client.post(f"/episodes/{first['id']}/stop", json={"outcome": "aborted"})
    ).status_code == 200
    again = await client.post(f"/episodes/{first['id']}/stop", json={"outcome": "aborted"})
    assert again.status_code == 409


async def test_no_space_refuses_the_episode_and_the_service_stays_up(cell: str, tmp_path: Path) -> None:
    async with make_harness(recorder_settings(cell, tmp_path / "rec", min_free_mb=10**12)) as h:
        response = await h.client.post("/episodes", json={"task": "x"})
        assert response.status_code == 507 and "MB free" in response.json()["detail"]
        listing = (await h.client.get("/episodes")).json()
        assert listing["running"] is None and listing["episodes"][0]["status"] == "failed"
        assert "MB free" in listing["episodes"][0]["error"]
        assert (await h.client.get("/healthz")).status_code == 200


async def test_an_unwritable_directory_makes_the_recorder_unready_not_dead(cell: str, tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    async with make_harness(recorder_settings(cell, blocker / "rec")) as h:
        ready = await h.client.get("/readyz")
        assert ready.status_code == 503 and "recordings directory unusable" in ready.text
        response = await h.client.post("/episodes", json={"task": "x"})
        assert response.status_code == 507 and response.json()["episode"]["status"] == "failed"
        assert (await h.client.get("/healthz")).status_code == 200


async def test_a_disk_error_mid_episode_fails_it_and_stops_the_cell(
    harness: Harness, monkeypatch: pytest.MonkeyPatch
) -> None:
    episode = (await harness.client.post("/episodes", json={"task": "x"})).json()
    assert (await asyncio.wait_for(harness.events.get(), 5)).message.kind is EpisodeEventKind.STARTED

    def full(self: EpisodeWriter, *args: object) -> None:
        raise WriteError(errno.ENOSPC, "No space left on device", str(self.path))

    monkeypatch.setattr(EpisodeWriter, "write", full)
    harness.raw["state"].put(*wire(robot_state()))
    stopped: EpisodeEvent = (await asyncio.wait_for(harness.events.get(), 5)).message
    assert stopped.kind is EpisodeEventKind.STOPPED and stopped.outcome == "aborted"
    for _ in range(50):
        info = (await harness.client.get(f"/episodes/{episode['id']}")).json()
        if info["status"] != "recording":
            break
        await asyncio.sleep(0.1)
    assert info["status"] == "failed" and "No space left" in info["error"]
    assert (await harness.client.get("/healthz")).status_code == 200
    assert (await harness.client.post("/episodes", json={"task": "next"})).status_code == 201
