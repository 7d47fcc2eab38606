"""Bus message -> MCAP records -> message: exact round trip, image channels, views, raw fallback."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.harness.samples import KEY, T0, frame_set, samples
from vlacell.contracts.messages import Message, encode, encoding_of, registered
from vlacell.contracts.messages.codec import DecodeError
from vlacell.mcap.convert import (
    Converter,
    Record,
    array_from_json,
    array_to_json,
    decode_image,
    reconstruct,
)
from vlacell.mcap.schemas import (
    COMPRESSED_IMAGE,
    IMAGE_SCHEMAS,
    RAW_IMAGE,
    ROLE_IMAGE,
    ROLE_PRIMARY,
    ROLE_RAW,
    ROLE_VIEW,
    recorded_json_schema,
)

SAMPLES = samples()


def round_trip(message: Message, converter: Converter | None = None) -> tuple[Message, list[Record]]:
    records = (converter or Converter()).convert(KEY, encode(message), encoding_of(type(message)), T0)
    images = {(r.topic, r.sequence): r for r in records if r.role == ROLE_IMAGE}
    (primary,) = [r for r in records if r.role == ROLE_PRIMARY]

    def lookup(topic: str, seq: int) -> bytes | np.ndarray:  # type: ignore[type-arg]
        record = images[(topic, seq)]
        assert record.schema is not None
        return decode_image(record.schema.name, record.payload)

    meta = primary.metadata
    return reconstruct(meta["vlacell.schema"], int(meta["vlacell.version"]), primary.payload, lookup), records


def test_every_registered_type_has_a_sample() -> None:
    assert set(SAMPLES) == set(registered())


@pytest.mark.parametrize("schema", sorted(SAMPLES))
def test_round_trip_is_exact(schema: str) -> None:
    message = SAMPLES[schema]
    back, records = round_trip(message)
    assert type(back) is type(message)
    assert encode(back) == encode(message)  # byte-identical on the wire, dtypes included
    if message == message:  # NaN arrays (the Ping sample) are not equal to themselves
        assert back == message
    primary = next(r for r in records if r.role == ROLE_PRIMARY)
    assert primary.topic == KEY and primary.message_encoding == "json"
    assert primary.schema is not None and primary.schema.name == schema
    assert primary.schema.encoding == "jsonschema"
    assert primary.metadata == {
        "vlacell.role": "primary",
        "vlacell.schema": schema,
        "vlacell.version": str(type(message).VERSION),
    }
    assert (primary.log_time_ns, primary.publish_time_ns, primary.sequence) == (
        T0,
        message.header.stamp_ns,
        message.header.seq,
    )
    assert b"$blob" not in primary.payload  # no codec descriptors leak into the recording
    json.loads(primary.payload)


@pytest.mark.parametrize("schema", sorted(SAMPLES))
def test_primary_json_matches_its_schema(schema: str) -> None:
    """Every top-level field is described, required fields are present (a full check needs jsonschema)."""
    message = SAMPLES[schema]
    _, records = round_trip(message)
    primary = next(r for r in records if r.role == ROLE_PRIMARY)
    body = json.loads(primary.payload)
    described = recorded_json_schema(type(message))
    assert set(body) <= set(described["properties"])
    assert set(described.get("required", ())) <= set(body)
    assert "$blob" not in json.dumps(described)
    try:
        import jsonschema  # type: ignore[import-untyped]
    except ImportError:
        return
    jsonschema.validate(body, described)


def test_images_leave_the_primary_for_foxglove_channels() -> None:
    converter = Converter()
    message = frame_set()
    _, first = round_trip(message, converter)
    _, second = round_trip(message, converter)
    images = [r for r in first if r.role == ROLE_IMAGE]
    assert [r.topic for r in images] == [f"{KEY}/image/top", f"{KEY}/image/wrist"]
    assert [r.schema for r in images] == [COMPRESSED_IMAGE, RAW_IMAGE]
    assert first.index(images[-1]) < first.index(next(r for r in first if r.role == ROLE_PRIMARY))
    assert all(r.metadata == {"vlacell.role": "image", "vlacell.key": KEY} for r in images)
    assert [r.publish_time_ns for r in images] == [f.header.stamp_ns for f in message.frames]
    # the per-topic image sequence counts up and the primary refers to it
    assert [r.sequence for r in second if r.role == ROLE_IMAGE] == [1, 1]
    body = json.loads(next(r for r in second if r.role == ROLE_PRIMARY).payload)
    assert body["frames"][0]["jpeg"] == {"$image": f"{KEY}/image/top", "sequence": 1}
    assert body["frames"][0]["pixels"] is None
    assert body["frames"][1]["pixels"] == {"$image": f"{KEY}/image/wrist", "sequence": 1}
    assert len(next(r for r in first if r.role == ROLE_PRIMARY).payload) < 2000


def test_robot_state_gets_foxglove_views() -> None:
    _, records = round_trip(SAMPLES["vlacell.robot.RobotState"])
    views = {r.topic: r for r in records if r.role == ROLE_VIEW}
    assert set(views) == {f"{KEY}/tf", f"{KEY}/tcp_pose", f"{KEY}/joints"}
    assert {v.schema.name for v in views.values() if v.schema} == {
        "foxglove.FrameTransforms",
        "foxglove.PoseInFrame",
        "foxglove.JointStates",
    }
    assert not IMAGE_SCHEMAS & {v.schema.name for v in views.values() if v.schema}


@pytest.mark.parametrize(
    ("payload", "encoding", "message_encoding", "why"),
    [
        (b"\x00garbage", encoding_of(type(SAMPLES["vlacell.robot.RobotState"])), None, "bad magic"),
        (b'{"a": 1}', "application/json", "application/json", "not a vlacell payload"),
        (b"hello", "", "application/octet-stream", "not a vlacell payload"),
        (
            b"VLC\x01",
            "application/x-vlacell;vlacell.robot.RobotState/99",
            None,
            "incompatible schema version",
        ),
        (b"VLC\x01", "application/x-vlacell;vlacell.nope.Nope/1", None, "unknown schema"),
    ],
    ids=["garbage", "foreign", "no-encoding", "newer-version", "unknown-schema"],
)
def test_undecodable_payloads_are_kept_raw(
    payload: bytes, encoding: str, message_encoding: str | None, why: str
) -> None:
    (record,) = Converter().convert(KEY, payload, encoding, T0)
    assert record.role == ROLE_RAW and record.schema is None
    assert record.payload == payload
    assert record.message_encoding == (message_encoding or encoding)
    assert record.metadata["vlacell.role"] == "raw"
    assert record.metadata["vlacell.encoding"] == encoding
    assert why in record.metadata["vlacell.error"]
    assert (record.log_time_ns, record.publish_time_ns) == (T0, T0)


@pytest.mark.parametrize(
    "arr",
    [
        np.array([1.0 / 3, 1e-45, 3.4e38], dtype=np.float32),
        np.array([2**63 - 1, -(2**63)], dtype=np.int64),
        np.array([[True, False]], dtype=bool),
        np.zeros((0, 3), dtype=np.uint16),
        np.array(5.5, dtype=np.float64),
        np.array([np.nan, np.inf, -np.inf, 0.0], dtype=np.float32),
    ],
    ids=["float32", "int64", "bool", "empty", "scalar", "non-finite"],
)
def test_arrays_round_trip_exactly(arr: np.ndarray) -> None:  # type: ignore[type-arg]
    back = array_from_json(json.loads(json.dumps(array_to_json(arr), allow_nan=False)))
    assert back.dtype == arr.dtype and back.shape == arr.shape
    assert np.array_equal(back, arr, equal_nan=arr.dtype.kind == "f")
    assert not back.flags.writeable


def test_reconstruct_reports_a_missing_image() -> None:
    records = Converter().convert(KEY, encode(frame_set()), encoding_of(type(frame_set())), T0)
    primary = next(r for r in records if r.role == ROLE_PRIMARY)

    def nothing(topic: str, seq: int) -> bytes:
        raise KeyError((topic, seq))

    with pytest.raises(DecodeError, match="image vlacell/test/image/top#0 is not in the recording"):
        reconstruct("vlacell.camera.FrameSet", 1, primary.payload, nothing)
