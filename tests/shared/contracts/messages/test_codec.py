"""The wire codec: every message type round-trips; every malformed payload gets a clear error."""

from __future__ import annotations

import gc
import json
import struct
from typing import Any

import numpy as np
import pytest

from vlacell.contracts.messages import (
    ActionChunk,
    CameraFrame,
    ChunkRequest,
    ChunkTiming,
    ClockTick,
    ControlMode,
    DecodeError,
    EpisodeEvent,
    EpisodeEventKind,
    EstopCommand,
    FrameSet,
    GripperCommand,
    Header,
    JointCommand,
    Message,
    ObjectPose,
    Observation,
    Ping,
    PixelFormat,
    PoseCommand,
    RobotInfo,
    RobotState,
    SceneState,
    SchemaError,
    TaskStatus,
    TwistCommand,
    decode,
    decode_as,
    encode,
    encoding_of,
    parse_encoding,
    register,
    registered,
)
from vlacell.contracts.messages.codec import MAGIC
from vlacell.contracts.reference import ActionMapping

H = Header(stamp_ns=1_700_000_000_000_000_000, seq=7, source="test", frame_id="base")
RNG = np.random.default_rng(0)
JPEG = b"\xff\xd8\xff\xe0fake-jpeg-body\xff\xd9"


def rgb(width: int = 32, height: int = 24) -> CameraFrame:
    pixels = RNG.integers(0, 256, (height, width, 3), dtype=np.uint8)
    return CameraFrame(header=H, camera="top", width_px=width, height_px=height, pixel_format=PixelFormat.RGB8,
                       pixels=pixels)  # fmt: skip


def examples() -> list[Message]:
    frames = FrameSet(
        header=H,
        frames=(
            rgb(),
            CameraFrame(header=H, camera="wrist", width_px=4, height_px=4, pixel_format="jpeg", jpeg=JPEG),
        ),
        complete=False,
        missing={"side": "stale: last frame 412 ms old"},
    )
    return [
        Ping(header=H, sent_monotonic_ns=5, payload=np.arange(64, dtype=np.uint8), checksum=123),
        rgb(),
        frames,
        RobotState(
            header=H,
            joint_positions_rad=(0.0, -1.57, 1.57, -1.57, -1.57, 0.0),
            joint_velocities_radps=(0.0,) * 6,
            tcp_position_m=(0.5, 0.1, 0.3),
            tcp_orientation_xyzw=(0.0, 1.0, 0.0, 0.0),
            tcp_linear_mps=(0.25, 0.0, 0.0),
            tcp_angular_radps=(0.0, 0.0, 0.0),
            gripper_position_m=0.025,
            mode=ControlMode.TWIST,
            applied_linear_mps=(0.25, 0.0, 0.0),
            applied_angular_radps=(0.0, 0.0, 0.0),
            applied_gripper_position_m=0.0,
            safety_reasons=("linear speed clamped to 0.25 m/s",),
            applied_observation_stamp_ns=H.stamp_ns - 40,
            applied_chunk_received_ns=H.stamp_ns - 9,
        ),
        PoseCommand(header=H, position_m=(0.5, 0.0, 0.3), orientation_xyzw=(0.0, 1.0, 0.0, 0.0)),
        JointCommand(header=H, positions_rad=(0.0, -1.57, 1.57, -1.57, -1.57, 0.0)),
        GripperCommand(header=H, position_m=0.01),
        ChunkRequest(header=H, remaining_steps=20, remaining_s=0.66, last_chunk_stamp_ns=5),
        RobotInfo(
            header=H,
            backend="ur_rtde",
            action_mapping=ActionMapping(),
            action_names=("a",),
            control_period_s=0.002,
        ),
        ClockTick(header=H, real_time_factor=0.42, paused=False),
        EstopCommand(header=H, reason="operator pressed the button"),
        SceneState(
            header=H,
            objects=(
                ObjectPose(
                    name="cube_green",
                    kind="cube",
                    color="green",
                    position_m=(0.6, 0.1, 0.02),
                    orientation_xyzw=(0.0, 0.0, 0.0, 1.0),
                ),
                ObjectPose(
                    name="box",
                    kind="box",
                    color="blue",
                    shape="square",
                    position_m=(0.6, -0.3, 0.0),
                    orientation_xyzw=(0.0, 0.0, 0.0, 1.0),
                ),
            ),
            scenario_seed=3,
        ),
        TaskStatus(header=H, grasped={"green": True}, in_box={"green": False}),
        TwistCommand(
            header=H, linear_mps=(0.05, 0.0, -0.01), angular_radps=(0.0, 0.0, 0.25), gripper_position_m=0.0
        ),
        ActionChunk(
            header=H,
            observation_stamp_ns=H.stamp_ns - 10,
            action_names=("linear_x.vel", "gripper.pos"),
            target_stamps_ns=H.stamp_ns + np.arange(50, dtype=np.int64) * 33_333_333,
            actions=RNG.standard_normal((50, 2)).astype(np.float32),
            timing=ChunkTiming(
                frameset_stamp_ns=H.stamp_ns - 8,
                request_ns=H.stamp_ns - 6,
                observation_ns=H.stamp_ns - 5,
                inference_start_ns=H.stamp_ns - 4,
                inference_end_ns=H.stamp_ns - 1,
            ),
        ),
        Observation(
            header=H,
            frames=frames,
            state_names=("x", "y"),
            state=np.array([0.5, 0.25], np.float32),
            task="Pick up the green cube and put it in the blue box.",
        ),
        EpisodeEvent(header=H, episode_id="ep-1", kind=EpisodeEventKind.STARTED, task="pick"),
    ]


@pytest.mark.parametrize("message", examples(), ids=lambda m: type(m).__name__)
def test_round_trip_is_exact(message: Message) -> None:
    payload = encode(message)
    back = decode(payload, encoding_of(type(message)))
    assert type(back) is type(message)
    assert back == message
    assert encode(back) == payload, "re-encoding a decoded message gives the same bytes"


def test_every_registered_schema_has_an_example() -> None:
    covered = {type(m).SCHEMA for m in examples()}
    assert covered == set(registered())


def test_arrays_travel_raw_not_as_json() -> None:
    frame = rgb(64, 64)
    payload = encode(frame)
    (length,) = struct.unpack_from("<I", payload, 4)
    body = json.loads(payload[8 : 8 + length])
    assert body["body"]["pixels"] == {"$blob": 0, "dtype": "uint8", "shape": [64, 64, 3]}
    assert len(payload) < 64 * 64 * 3 + length + 16  # raw bytes, no base64 inflation
    assert frame.pixels is not None and frame.pixels.tobytes() in payload


def test_decoded_arrays_are_read_only_views() -> None:
    back = decode_as(CameraFrame, encode(rgb()))
    assert back.pixels is not None and not back.pixels.flags.writeable
    with pytest.raises(ValueError, match="read-only"):
        back.pixels[0, 0, 0] = 1


def test_decoded_arrays_share_the_received_buffer_and_keep_it_alive() -> None:
    """Zero-copy decode: the pixels are a view of the payload's bytes (no copy), and the view holds the buffer:
    with the message and every other reference to the payload gone, the array still reads the right values,
    because its ``base`` chain ends at the payload (the codec's lifetime rule)."""
    frame = rgb()
    assert frame.pixels is not None
    payload = encode(frame)
    back = decode_as(CameraFrame, payload)
    assert back.pixels is not None
    whole = np.frombuffer(payload, dtype=np.uint8)
    assert np.shares_memory(back.pixels, whole), "decoded pixels must be a view of the received bytes"
    assert not np.shares_memory(frame.pixels, whole)  # the control: the sender's array is not in the payload
    assert not back.pixels.flags.writeable
    owner: object = back.pixels
    while isinstance(owner, np.ndarray | memoryview):
        owner = owner.base if isinstance(owner, np.ndarray) else owner.obj
    assert owner is payload, f"the view's base chain ends at {type(owner).__name__}, not the payload"
    pixels = back.pixels
    del back, payload, whole, owner
    gc.collect()
    junk = [encode(frame) for _ in range(8)]  # reuse freed memory, if any was freed under the view
    assert np.array_equal(pixels, frame.pixels), "the view outlives the message and the caller's payload"
    assert len(junk) == 8


def test_a_mutable_payload_is_viewed_not_copied() -> None:
    """The documented caveat: arrays decoded from a bytearray see later changes to it (they are views)."""
    frame = rgb()
    assert frame.pixels is not None
    buffer = bytearray(encode(frame))
    back = decode_as(CameraFrame, buffer)
    assert back.pixels is not None and np.array_equal(back.pixels, frame.pixels)
    first = int(back.pixels.flat[0])
    offset = (
        back.pixels.__array_interface__["data"][0]
        - np.frombuffer(buffer, np.uint8).__array_interface__["data"][0]
    )
    buffer[offset] = (first + 1) % 256
    assert int(back.pixels.flat[0]) == (first + 1) % 256


def test_blobs_are_8_byte_aligned() -> None:
    chunk = next(m for m in examples() if isinstance(m, ActionChunk))
    payload = encode(chunk)
    back = decode_as(ActionChunk, payload)
    for arr in (back.actions, back.target_stamps_ns):
        base = np.frombuffer(payload, np.uint8)
        offset = arr.__array_interface__["data"][0] - base.__array_interface__["data"][0]
        assert offset % 8 == 0


def test_big_endian_arrays_are_normalised() -> None:
    ping = Ping(header=H, sent_monotonic_ns=0, payload=np.arange(4, dtype=">i4"), checksum=0)
    assert ping.payload.dtype == np.dtype("<i4") and ping.payload.tolist() == [0, 1, 2, 3]
    chunk_stamps = np.arange(3, dtype=">i8")
    chunk = ActionChunk(header=H, observation_stamp_ns=0, action_names=("a",), target_stamps_ns=chunk_stamps,
                        actions=np.zeros((3, 1), np.float32))  # fmt: skip
    assert decode_as(ActionChunk, encode(chunk)).target_stamps_ns.dtype == np.dtype("<i8")


def _frame(body: dict[str, Any], blob: bytes = b"") -> bytes:
    header = json.dumps(body).encode()
    pad = -(8 + len(header)) % 8
    return MAGIC + struct.pack("<I", len(header)) + header + b"\0" * pad + blob


MALFORMED: list[tuple[str, bytes, str]] = [
    ("empty", b"", "shorter than"),
    ("bad magic", b"XXXX\x00\x00\x00\x00", "bad magic"),
    ("length past end", MAGIC + struct.pack("<I", 1000) + b"{}", "runs past"),
    ("not json", MAGIC + struct.pack("<I", 3) + b"{{{", "JSON body unreadable"),
    ("not utf-8", MAGIC + struct.pack("<I", 2) + b"\xff\xfe", "JSON body unreadable"),
    ("no body", _frame({"blobs": []}), "lacks"),
    ("blob past end", _frame({"blobs": [[0, 99]], "body": {}}), "invalid"),
    ("negative blob", _frame({"blobs": [[-1, 1]], "body": {}}), "invalid"),
    (
        "blob index out of range",
        _frame({"blobs": [], "body": {"payload": {"$blob": 3, "dtype": "uint8", "shape": [1]}}}),
        "out of range",
    ),
    (
        "shape does not match bytes",
        _frame(
            {"blobs": [[0, 4]], "body": {"payload": {"$blob": 0, "dtype": "uint8", "shape": [5]}}}, b"abcd"
        ),
        "does not match",
    ),
    (
        "forbidden dtype",
        _frame(
            {"blobs": [[0, 8]], "body": {"payload": {"$blob": 0, "dtype": "object", "shape": [1]}}}, b"x" * 8
        ),
        "bad array descriptor",
    ),
    (
        "validation failure",
        _frame(
            {
                "blobs": [[0, 1]],
                "body": {
                    "header": H.model_dump(),
                    "sent_monotonic_ns": -1,
                    "payload": {"$blob": 0, "dtype": "uint8", "shape": [1]},
                    "checksum": 0,
                },
            },
            b"x",
        ),
        "failed validation",
    ),
    (
        "extra field",
        _frame(
            {
                "blobs": [[0, 1]],
                "body": {
                    "header": H.model_dump(),
                    "sent_monotonic_ns": 1,
                    "evil": 1,
                    "payload": {"$blob": 0, "dtype": "uint8", "shape": [1]},
                    "checksum": 0,
                },
            },
            b"x",
        ),
        "failed validation",
    ),
    (
        "dtype that is not a name",
        _frame(
            {"blobs": [[0, 8]], "body": {"payload": {"$blob": 0, "dtype": ["uint8"], "shape": [8]}}}, b"x" * 8
        ),
        "bad array descriptor",
    ),
    ("integer past 64 bits", _frame({"blobs": [], "body": {"x": 2**70}}), "outside the int64 range"),
    (
        "integer between int64 and uint64",
        _frame({"blobs": [], "body": {"x": 2**63 + 5}}),
        "outside the int64",
    ),
    (
        "integer written as a huge float",
        _frame({"blobs": [], "body": {"x": 1e300}}),
        "outside the int64 range",
    ),
    ("infinity literal", MAGIC + struct.pack("<I", 31) + b'{"blobs":[],"body":{"x":1e999}}', "unreadable"),
    ("NaN literal", MAGIC + struct.pack("<I", 29) + b'{"blobs":[],"body":{"x":NaN}}', "unreadable"),
    (
        "nan smuggled in json",
        _frame(
            {
                "blobs": [],
                "body": {"header": H.model_dump(), "linear_mps": ["NaN", 0, 0], "angular_radps": [0, 0, 0]},
            }
        ),
        "failed validation",
    ),
]


@pytest.mark.parametrize(
    ("payload", "reason"), [(p, r) for _, p, r in MALFORMED], ids=[n for n, _, _ in MALFORMED]
)
def test_malformed_payloads_raise_decode_error(payload: bytes, reason: str) -> None:
    cls = TwistCommand if "nan" in reason or b"linear_mps" in payload else Ping
    with pytest.raises(DecodeError, match=reason):
        decode_as(cls, payload)


@pytest.mark.parametrize(
    ("encoding", "reason"),
    [
        ("application/json", "not a vlacell payload"),
        ("application/x-vlacell", "not a vlacell payload"),
        ("application/x-vlacell;vlacell.diag.Ping", "malformed schema"),
        ("application/x-vlacell;vlacell.diag.Ping/x", "malformed schema"),
        ("application/x-vlacell;vlacell.nope.Thing/1", "unknown schema 'vlacell.nope.Thing'"),
        ("application/x-vlacell;vlacell.diag.Ping/2", "incompatible schema version: vlacell.diag.Ping v2"),
    ],
)
def test_unknown_or_incompatible_schemas_raise_schema_error(encoding: str, reason: str) -> None:
    payload = encode(examples()[0])
    with pytest.raises(SchemaError, match=reason):
        decode(payload, encoding)


def test_encoding_names_schema_and_version() -> None:
    assert encoding_of(Ping) == "application/x-vlacell;vlacell.diag.Ping/1"
    assert parse_encoding(encoding_of(RobotState)) == ("vlacell.robot.RobotState", 3)


@pytest.mark.parametrize(("cls", "old"), [(ActionChunk, 1), (RobotState, 2)])
def test_a_bumped_schema_still_reads_the_version_before(cls: type[Message], old: int) -> None:
    """A v1 chunk / v2 state (a recording made before the chain stamps) decodes, without the new field; a version
    that was never compatible still does not."""
    message = next(m for m in examples() if type(m) is cls)
    new_field = "timing" if cls is ActionChunk else "applied_chunk_received_ns"
    body = {k: v for k, v in message.__dict__.items() if k != new_field}
    payload = encode(cls.model_construct(**body))  # what a producer of the old version wrote
    assert new_field in type(message).model_fields and getattr(message, new_field) is not None  # the control
    decoded = decode(payload, f"application/x-vlacell;{cls.SCHEMA}/{old}")
    assert type(decoded) is cls and getattr(decoded, new_field) is None
    assert decoded.header == message.header
    with pytest.raises(
        SchemaError, match=rf"{cls.SCHEMA} v{old - 1} received, this process reads v{old}, v{cls.VERSION}"
    ):
        decode(payload, f"application/x-vlacell;{cls.SCHEMA}/{old - 1}")
    with pytest.raises(SchemaError, match=rf"v{cls.VERSION + 1} received"):
        decode(payload, f"application/x-vlacell;{cls.SCHEMA}/{cls.VERSION + 1}")


def test_an_older_version_is_validated_as_strictly() -> None:
    """Reading v1 as v2 loosens nothing: a v1-labelled payload with a field no version has is refused."""
    chunk = next(m for m in examples() if type(m) is ActionChunk)
    doc_payload = encode(chunk)
    prefix = struct.unpack_from("<4sI", doc_payload)
    body = json.loads(doc_payload[8 : 8 + prefix[1]])
    body["body"]["bogus_ns"] = 1
    header = json.dumps(body).encode()
    rest = doc_payload[8 + prefix[1] :]
    pad = (-(8 + len(header))) % 8
    old_pad = (-(8 + prefix[1])) % 8
    forged = MAGIC + struct.pack("<I", len(header)) + header + bytes(pad) + rest[old_pad:]
    with pytest.raises(DecodeError, match="bogus_ns"):
        decode(forged, "application/x-vlacell;vlacell.policy.ActionChunk/1")


def test_register_refuses_reads_versions_that_are_not_older() -> None:
    class Later(Message):
        SCHEMA = "vlacell.test.Later"
        VERSION = 2
        READS_VERSIONS = frozenset({2})

    with pytest.raises(ValueError, match="below 2"):
        register(Later)


def test_a_non_finite_float_never_encodes() -> None:
    """The models refuse NaN; one built without validation is refused by the encoder (never sent as null)."""
    good = TwistCommand(header=H, linear_mps=(0.1, 0.0, 0.0), angular_radps=(0.0, 0.0, 0.0))
    assert decode_as(TwistCommand, encode(good)) == good  # the control
    for bad in (float("nan"), float("inf")):
        forged = TwistCommand.model_construct(
            header=H, linear_mps=(bad, 0.0, 0.0), angular_radps=(0.0, 0.0, 0.0)
        )
        with pytest.raises(ValueError, match="finite floats only"):
            encode(forged)


def test_an_integer_past_64_bits_never_encodes() -> None:
    forged = Ping.model_construct(
        header=H, sent_monotonic_ns=2**64, payload=np.zeros(1, np.uint8), checksum=0
    )
    with pytest.raises(TypeError, match="64-bit"):
        encode(forged)
