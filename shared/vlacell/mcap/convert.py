"""Bus messages <-> MCAP records: the recording format of the vlacell recorder.

One MCAP file per episode (written by :class:`vlacell.mcap.writer.EpisodeWriter`: chunked, zstd, chunks
of about 1 MiB). Every bus message arrives as (Zenoh key, payload, Zenoh encoding, receive time) and becomes
one or more MCAP messages:

**Primary channel** (a payload whose encoding is ``application/x-vlacell;<schema>/<version>`` and decodes):
topic = the Zenoh key, message encoding ``json``, schema ``jsonschema`` named after the message's ``SCHEMA``
(see :func:`vlacell.mcap.schemas.json_schema_for`), channel metadata ``{"vlacell.role": "primary",
"vlacell.schema": name, "vlacell.version": "<version>"}``. The payload is the message as compact UTF-8 JSON:

- array fields as ``{"dtype": "float32", "shape": [T, D], "data": [flat C-order list]}`` (exact for every
  wire dtype; non-finite floats as the strings ``"NaN"``, ``"Infinity"``, ``"-Infinity"``);
- bytes fields that are not images as ``{"$base64": "..."}``; enums as their values, tuples as lists;
- the image of every :class:`~vlacell.contracts.messages.CameraFrame` in the message tree (a standalone frame, the
  frames of a ``FrameSet``, the frames of an ``Observation``) is moved out: its field (``pixels`` for rgb8,
  ``jpeg`` for jpeg) becomes ``{"$image": "<image topic>", "sequence": n}``; the other field stays ``null``.

MCAP ``sequence`` = ``header.seq`` (mod 2**32), ``publish_time`` = ``header.stamp_ns``, ``log_time`` = the
receive time.

**Image channels** (``vlacell.role`` = ``image``, ``vlacell.key`` = the primary key): topic
``<key>/image/<camera>``, protobuf ``foxglove.CompressedImage`` (format ``jpeg``) for jpeg frames or
``foxglove.RawImage`` (encoding ``rgb8``, step = 3 * width) for rgb8 frames; timestamp = the frame's
``header.stamp_ns``, ``frame_id`` = the camera name. The MCAP ``sequence`` counts per image topic from 0 and
is the ``n`` of the reference. Image messages are written just before their primary message, with the same
log time (and publish time = the frame's stamp).

**Views** (``vlacell.role`` = ``view``, for Foxglove only; replay and export skip them), from a
``RobotState`` on key K: ``K/tf`` (``foxglove.FrameTransforms``, ``base`` -> ``tcp``), ``K/tcp_pose``
(``foxglove.PoseInFrame`` in ``base``), ``K/joints`` (``foxglove.JointStates``: the six UR joints in rad and
rad/s, plus ``gripper`` opening in m).

**Raw channels** (any other payload, or a vlacell payload that fails to decode): topic = the key, message
encoding = the Zenoh encoding (``application/octet-stream`` if empty), no schema, metadata
``{"vlacell.role": "raw", "vlacell.error": <why the first message on it was not decoded>,
"vlacell.encoding": <the Zenoh encoding exactly>}``; payload = the bytes received, publish time = log time.

**Metadata records**: ``vlacell.episode`` (written by the service at start) and ``vlacell.outcome`` (at stop),
``vlacell.recovery`` (by :func:`vlacell.mcap.recover.recover`).

:class:`Converter` goes one way (stateful: image sequence counters; one thread), :func:`reconstruct` the
other (pure).
"""

from __future__ import annotations

import base64
import json
import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import Enum
from typing import Any, Final

import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.JointState_pb2 import JointState
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from pydantic import BaseModel, ValidationError

from vlacell.contracts.messages.base import WIRE_NUMPY_DTYPES, Message, SchemaError, lookup
from vlacell.contracts.messages.camera import CameraFrame, PixelFormat
from vlacell.contracts.messages.codec import DecodeError, decode
from vlacell.contracts.messages.robot import RobotState
from vlacell.mcap.schemas import (
    COMPRESSED_IMAGE,
    FRAME_TRANSFORMS,
    JOINT_STATES,
    JSON_ENCODING,
    META_ENCODING,
    META_ERROR,
    META_KEY,
    META_SCHEMA,
    META_VERSION,
    POSE_IN_FRAME,
    PROTOBUF_ENCODING,
    RAW_IMAGE,
    ROLE,
    ROLE_IMAGE,
    ROLE_PRIMARY,
    ROLE_RAW,
    ROLE_VIEW,
    ChannelSchema,
    json_schema_for,
)

log = logging.getLogger(__name__)

OCTET_STREAM: Final = "application/octet-stream"
#: joint names of the ``joints`` view, in ``RobotState.joint_positions_rad`` order
UR_JOINTS: Final = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
GRIPPER_JOINT: Final = "gripper"
BASE_FRAME: Final = "base"
TCP_FRAME: Final = "tcp"
_SEQ_MASK: Final = 0xFFFFFFFF
_MAX_ERROR_CHARS: Final = 500
_SCALARS: Final = (int, float, str, bool, type(None))
_NONFINITE: Final = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}
_JSON: Final = json.JSONEncoder(separators=(",", ":"), allow_nan=False, ensure_ascii=False)

#: a decoded image: JPEG bytes or a read-only uint8 (H, W, 3) array
ImageData = bytes | np.ndarray[Any, Any]
#: (image topic, sequence) -> that image, for :func:`reconstruct`; raises ``KeyError`` if it has none
ImageLookup = Callable[[str, int], ImageData]


@dataclass(frozen=True)
class Record:
    """One MCAP message and the channel it belongs to.

    A channel is identified by (``topic``, ``role``, ``message_encoding``, ``schema``); ``metadata`` is the
    channel's metadata (written with the channel when it first appears). Times in ns.
    """

    topic: str
    role: str
    message_encoding: str
    schema: ChannelSchema | None
    metadata: Mapping[str, str]
    payload: bytes
    log_time_ns: int
    publish_time_ns: int
    sequence: int


def image_topic(key: str, camera: str) -> str:
    """The image channel topic of ``camera``'s frames in messages on ``key``."""
    return f"{key}/image/{camera}"


class Converter:
    """Turns received bus messages into :class:`Record` lists. Keeps the per-image-topic sequence counters.

    Not thread-safe: one writer thread owns it.
    """

    def __init__(self) -> None:
        self._image_seq: dict[str, int] = {}

    def convert(self, key: str, payload: bytes, encoding: str, log_time_ns: int) -> list[Record]:
        """The records of one received message: images first, then the primary, then views; or one raw record.

        Never raises for a bad payload (it is recorded raw, and :func:`is_raw` tells); raises ``TypeError``
        only for arguments of the wrong type.
        """
        return self.decode_and_convert(key, payload, encoding, log_time_ns)[1]

    def decode_and_convert(
        self, key: str, payload: bytes, encoding: str, log_time_ns: int
    ) -> tuple[Message | None, list[Record]]:
        """:meth:`convert`, also returning the decoded message (None when it is recorded raw)."""
        if not isinstance(payload, bytes | bytearray | memoryview):
            raise TypeError(f"payload must be bytes, got {type(payload).__name__}")
        try:
            message = decode(payload, encoding)
        except (SchemaError, DecodeError) as exc:
            return None, [raw_record(key, bytes(payload), encoding, log_time_ns, str(exc)[:1000])]
        except (RecursionError, OverflowError, MemoryError) as exc:  # a hostile payload the codec let through
            reason = f"undecodable: {type(exc).__name__}"
            return None, [raw_record(key, bytes(payload), encoding, log_time_ns, reason)]
        try:
            return message, self.convert_message(key, message, log_time_ns)
        except (TypeError, ValueError, OverflowError, RecursionError) as exc:
            log.exception("could not convert a %s on %s; recording it raw", message.SCHEMA, key)
            reason = f"conversion failed: {type(exc).__name__}: {str(exc)[:500]}"
            return None, [raw_record(key, bytes(payload), encoding, log_time_ns, reason)]

    def convert_message(self, key: str, message: Message, log_time_ns: int) -> list[Record]:
        """The records of an already decoded message. Raises ``TypeError``/``ValueError`` for an odd field."""
        images: list[Record] = []
        body = self._to_json(message, key, log_time_ns, images)
        cls = type(message)
        primary = Record(
            topic=key,
            role=ROLE_PRIMARY,
            message_encoding=JSON_ENCODING,
            schema=json_schema_for(cls),
            metadata={ROLE: ROLE_PRIMARY, META_SCHEMA: cls.SCHEMA, META_VERSION: str(cls.VERSION)},
            payload=_JSON.encode(body).encode(),
            log_time_ns=log_time_ns,
            publish_time_ns=message.header.stamp_ns,
            sequence=message.header.seq & _SEQ_MASK,
        )
        records = [*images, primary]
        if isinstance(message, RobotState):
            records.extend(robot_views(key, message, log_time_ns))
        return records

    def _to_json(self, value: Any, key: str, log_time_ns: int, images: list[Record]) -> Any:
        kind = type(value)
        if kind in _SCALARS:
            return value
        if kind is CameraFrame:
            return self._frame(value, key, log_time_ns, images)
        if isinstance(value, BaseModel):
            return {name: self._to_json(v, key, log_time_ns, images) for name, v in value.__dict__.items()}
        if kind is np.ndarray:
            return array_to_json(value)
        if kind is tuple or kind is list:
            return [self._to_json(v, key, log_time_ns, images) for v in value]
        if isinstance(value, Enum):
            return value.value
        if kind is dict:
            return {str(k): self._to_json(v, key, log_time_ns, images) for k, v in value.items()}
        if isinstance(value, bytes | bytearray | memoryview):
            return {"$base64": base64.b64encode(value).decode("ascii")}
        raise TypeError(f"cannot record a field of type {kind.__name__}")

    def _frame(self, frame: CameraFrame, key: str, log_time_ns: int, images: list[Record]) -> dict[str, Any]:
        topic = image_topic(key, frame.camera)
        seq = self._image_seq.get(topic, 0)
        self._image_seq[topic] = seq + 1
        stamp = frame.header.stamp_ns
        if frame.pixel_format is PixelFormat.JPEG:
            assert frame.jpeg is not None  # the model's validator guarantees it
            proto: CompressedImage | RawImage = CompressedImage(
                frame_id=frame.camera, data=frame.jpeg, format="jpeg"
            )
            schema, field = COMPRESSED_IMAGE, "jpeg"
        else:
            assert frame.pixels is not None
            proto = RawImage(
                frame_id=frame.camera,
                width=frame.width_px,
                height=frame.height_px,
                encoding="rgb8",
                step=3 * frame.width_px,
                data=np.ascontiguousarray(frame.pixels).tobytes(),
            )
            schema, field = RAW_IMAGE, "pixels"
        proto.timestamp.FromNanoseconds(stamp)
        images.append(
            Record(
                topic=topic,
                role=ROLE_IMAGE,
                message_encoding=PROTOBUF_ENCODING,
                schema=schema,
                metadata={ROLE: ROLE_IMAGE, META_KEY: key},
                payload=proto.SerializeToString(),
                log_time_ns=log_time_ns,
                publish_time_ns=stamp,
                sequence=seq & _SEQ_MASK,
            )
        )
        body: dict[str, Any] = {}
        for name, value in frame.__dict__.items():
            if name == field:
                body[name] = {"$image": topic, "sequence": seq}
            else:
                body[name] = self._to_json(value, key, log_time_ns, images)
        return body


def raw_record(key: str, payload: bytes, encoding: str, log_time_ns: int, reason: str) -> Record:
    """The record of a payload that is stored as received (``reason``: why it was not decoded)."""
    return Record(
        topic=key,
        role=ROLE_RAW,
        message_encoding=encoding or OCTET_STREAM,
        schema=None,
        metadata={ROLE: ROLE_RAW, META_ERROR: reason[:_MAX_ERROR_CHARS], META_ENCODING: encoding},
        payload=payload,
        log_time_ns=log_time_ns,
        publish_time_ns=log_time_ns,
        sequence=0,
    )


def robot_views(key: str, state: RobotState, log_time_ns: int) -> list[Record]:
    """The Foxglove views of a robot state: TCP transform, TCP pose, joint states."""
    stamp = state.header.stamp_ns
    x, y, z = state.tcp_position_m
    qx, qy, qz, qw = state.tcp_orientation_xyzw
    transform = FrameTransform(
        parent_frame_id=BASE_FRAME,
        child_frame_id=TCP_FRAME,
        translation=Vector3(x=x, y=y, z=z),
        rotation=Quaternion(x=qx, y=qy, z=qz, w=qw),
    )
    transform.timestamp.FromNanoseconds(stamp)
    pose = PoseInFrame(
        frame_id=BASE_FRAME,
        pose=Pose(position=Vector3(x=x, y=y, z=z), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw)),
    )
    pose.timestamp.FromNanoseconds(stamp)
    joints = JointStates(
        joints=[
            *(
                JointState(name=name, position=p, velocity=v)
                for name, p, v in zip(
                    UR_JOINTS, state.joint_positions_rad, state.joint_velocities_radps, strict=True
                )
            ),
            JointState(name=GRIPPER_JOINT, position=state.gripper_position_m),
        ]
    )
    joints.timestamp.FromNanoseconds(stamp)
    views: list[tuple[str, ChannelSchema, Any]] = [
        ("tf", FRAME_TRANSFORMS, FrameTransforms(transforms=[transform])),
        ("tcp_pose", POSE_IN_FRAME, pose),
        ("joints", JOINT_STATES, joints),
    ]
    return [
        Record(
            topic=f"{key}/{suffix}",
            role=ROLE_VIEW,
            message_encoding=PROTOBUF_ENCODING,
            schema=schema,
            metadata={ROLE: ROLE_VIEW, META_KEY: key},
            payload=proto.SerializeToString(),
            log_time_ns=log_time_ns,
            publish_time_ns=stamp,
            sequence=state.header.seq & _SEQ_MASK,
        )
        for suffix, schema, proto in views
    ]


def array_to_json(arr: np.ndarray[Any, Any]) -> dict[str, Any]:
    """``{"dtype", "shape", "data"}`` of an array; exact for every wire dtype."""
    data: list[Any] = arr.ravel().tolist()
    if arr.dtype.kind == "f" and not bool(np.isfinite(arr).all()):
        data = [_float_json(v) for v in data]
    return {"dtype": arr.dtype.name, "shape": list(arr.shape), "data": data}


def _float_json(value: float) -> float | str:
    if math.isnan(value):
        return "NaN"
    if math.isinf(value):
        return "Infinity" if value > 0 else "-Infinity"
    return value


def _is_array_json(value: dict[str, Any]) -> bool:
    return (
        value.keys() == {"dtype", "shape", "data"}
        and value["dtype"] in WIRE_NUMPY_DTYPES
        and isinstance(value["shape"], list)
        and isinstance(value["data"], list)
    )


def array_from_json(value: Mapping[str, Any]) -> np.ndarray[Any, Any]:
    """The read-only array of an ``{"dtype", "shape", "data"}`` object. Raises ``DecodeError`` if malformed."""
    dtype = WIRE_NUMPY_DTYPES[value["dtype"]]
    shape = value["shape"]
    data = value["data"]
    if dtype.kind == "f":
        data = [_NONFINITE.get(v, v) if isinstance(v, str) else v for v in data]
    if not all(type(n) is int and n >= 0 for n in shape) or math.prod(shape) != len(data):
        raise DecodeError(f"array of shape {shape} cannot hold {len(data)} elements")
    try:
        arr = np.array(data, dtype=dtype).reshape(shape)
    except (TypeError, ValueError, OverflowError) as exc:
        raise DecodeError(f"bad {value['dtype']} array data: {exc}") from exc
    arr.flags.writeable = False
    return arr


def decode_image(schema_name: str, data: bytes) -> ImageData:
    """The image of an image channel message: JPEG bytes (CompressedImage) or a uint8 (H, W, 3) array.

    Raises ``DecodeError`` for an unknown schema, a format other than jpeg/rgb8, or an inconsistent size.
    """
    if schema_name == COMPRESSED_IMAGE.name:
        compressed: CompressedImage = CompressedImage.FromString(data)
        if compressed.format != "jpeg":
            raise DecodeError(f"image format {compressed.format!r} is not jpeg")
        return compressed.data
    if schema_name == RAW_IMAGE.name:
        raw: RawImage = RawImage.FromString(data)
        width, height, step = raw.width, raw.height, raw.step
        if raw.encoding != "rgb8" or step < 3 * width or len(raw.data) != step * height:
            raise DecodeError(
                f"raw image {raw.encoding} {width}x{height} step {step} with {len(raw.data)} bytes is not rgb8"
            )
        rows = np.frombuffer(raw.data, dtype=np.uint8).reshape(height, step)
        pixels = np.ascontiguousarray(rows[:, : 3 * width]).reshape(height, width, 3)
        pixels.flags.writeable = False
        return pixels
    raise DecodeError(f"{schema_name!r} is not an image schema")


def _from_json(value: Any, images: ImageLookup) -> Any:
    if isinstance(value, list):
        return [_from_json(v, images) for v in value]
    if not isinstance(value, dict):
        return value
    if "$image" in value:
        topic, seq = value.get("$image"), value.get("sequence")
        if not isinstance(topic, str) or not isinstance(seq, int):
            raise DecodeError(f"bad image reference {value!r}")
        try:
            return images(topic, seq)
        except KeyError:
            raise DecodeError(f"image {topic}#{seq} is not in the recording") from None
    if "$base64" in value and len(value) == 1:
        try:
            return base64.b64decode(value["$base64"], validate=True)
        except (TypeError, ValueError) as exc:
            raise DecodeError(f"bad base64 bytes field: {exc}") from exc
    if _is_array_json(value):
        return array_from_json(value)
    return {k: _from_json(v, images) for k, v in value.items()}


def reconstruct(schema: str, version: int, payload: bytes, images: ImageLookup) -> Message:
    """The message of a primary channel payload (channel metadata gives ``schema`` and ``version``).

    ``images`` resolves the image references (see :func:`decode_image`). Raises :class:`SchemaError` if this
    process does not know ``schema`` at ``version``, :class:`DecodeError` for a malformed payload, a missing
    image or a message that fails validation.
    """
    cls = lookup(schema, version)
    try:
        doc = json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DecodeError(f"{schema} payload is not JSON: {exc}") from exc
    body = _from_json(doc, images)
    try:
        return cls.model_validate(body)
    except ValidationError as exc:
        raise DecodeError(f"{schema} v{version} failed validation: {exc}") from exc
