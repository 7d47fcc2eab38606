"""MCAP channel schemas of a recording: JSON schemas of the vlacell messages, Foxglove protobuf schemas.

- :func:`json_schema_for` turns a message class's pydantic JSON schema into the schema of its recorded JSON
  form (see :mod:`vlacell.mcap.convert`): array fields become ``{dtype, shape, data}``, camera images
  become ``{"$image": topic, "sequence": n}`` references, other bytes fields ``{"$base64": ...}``.
- :data:`COMPRESSED_IMAGE`, :data:`RAW_IMAGE`, :data:`FRAME_TRANSFORMS`, :data:`POSE_IN_FRAME` and
  :data:`JOINT_STATES` are the well-known ``foxglove.*`` protobuf schemas, each carrying the complete
  ``FileDescriptorSet`` of its message (dependencies included) so Foxglove and ``mcap_protobuf`` decode it
  without the ``.proto`` files.

Everything here is computed once and cached; the functions are thread-safe.
"""

from __future__ import annotations

import copy
import functools
import json
from dataclasses import dataclass
from typing import Any, Final

from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap_protobuf.schema import build_file_descriptor_set

from vlacell.contracts.messages.base import WIRE_DTYPES, Message

#: channel metadata keys and the roles a channel can have
ROLE: Final = "vlacell.role"
ROLE_PRIMARY: Final = "primary"
ROLE_IMAGE: Final = "image"
ROLE_VIEW: Final = "view"
ROLE_RAW: Final = "raw"
META_SCHEMA: Final = "vlacell.schema"
META_VERSION: Final = "vlacell.version"
META_KEY: Final = "vlacell.key"
META_ERROR: Final = "vlacell.error"
META_ENCODING: Final = "vlacell.encoding"

JSON_ENCODING: Final = MessageEncoding.JSON
PROTOBUF_ENCODING: Final = MessageEncoding.Protobuf


@dataclass(frozen=True)
class ChannelSchema:
    """An MCAP schema record's content: name, schema encoding (``jsonschema``, ``protobuf``) and data."""

    name: str
    encoding: str
    data: bytes = b""


def _protobuf_schema(message_class: Any) -> ChannelSchema:
    descriptors = build_file_descriptor_set(message_class)
    data: bytes = descriptors.SerializeToString()
    name: str = message_class.DESCRIPTOR.full_name
    return ChannelSchema(name=name, encoding=SchemaEncoding.Protobuf, data=data)


COMPRESSED_IMAGE: Final = _protobuf_schema(CompressedImage)
RAW_IMAGE: Final = _protobuf_schema(RawImage)
FRAME_TRANSFORMS: Final = _protobuf_schema(FrameTransforms)
POSE_IN_FRAME: Final = _protobuf_schema(PoseInFrame)
JOINT_STATES: Final = _protobuf_schema(JointStates)
#: image schemas by name, for readers
IMAGE_SCHEMAS: Final = frozenset({COMPRESSED_IMAGE.name, RAW_IMAGE.name})

ARRAY_JSON_SCHEMA: Final[dict[str, Any]] = {
    "type": "object",
    "description": "array: dtype, shape and the elements flattened in C order (non-finite floats as the "
    'strings "NaN", "Infinity", "-Infinity")',
    "properties": {
        "dtype": {"type": "string", "enum": sorted(WIRE_DTYPES)},
        "shape": {"type": "array", "items": {"type": "integer", "minimum": 0}},
        "data": {"type": "array", "items": {"type": ["number", "boolean", "string"]}},
    },
    "required": ["dtype", "shape", "data"],
    "additionalProperties": False,
}
IMAGE_REF_JSON_SCHEMA: Final[dict[str, Any]] = {
    "type": "object",
    "description": "the image is the message with this MCAP sequence number on this image channel topic",
    "properties": {"$image": {"type": "string"}, "sequence": {"type": "integer", "minimum": 0}},
    "required": ["$image", "sequence"],
    "additionalProperties": False,
}
BYTES_JSON_SCHEMA: Final[dict[str, Any]] = {
    "type": "object",
    "properties": {"$base64": {"type": "string", "contentEncoding": "base64"}},
    "required": ["$base64"],
    "additionalProperties": False,
}
_IMAGE_FIELDS: Final = ("pixels", "jpeg")


def _is_codec_array(node: dict[str, Any]) -> bool:
    props = node.get("properties")
    return isinstance(props, dict) and "$blob" in props


def _is_bytes(node: dict[str, Any]) -> bool:
    return node.get("type") == "string" and node.get("format") == "binary"


def _is_camera_frame(node: dict[str, Any]) -> bool:
    props = node.get("properties")
    return node.get("title") == "CameraFrame" and isinstance(props, dict) and set(_IMAGE_FIELDS) <= set(props)


def _adjust(node: Any) -> Any:
    """The recorded-JSON form of a pydantic JSON schema node (a fresh structure; the input is not changed)."""
    if isinstance(node, list):
        return [_adjust(item) for item in node]
    if not isinstance(node, dict):
        return node
    if _is_codec_array(node):
        return copy.deepcopy(ARRAY_JSON_SCHEMA)
    if _is_bytes(node):
        return copy.deepcopy(BYTES_JSON_SCHEMA)
    out = {key: _adjust(value) for key, value in node.items()}
    if _is_camera_frame(node):
        for name in _IMAGE_FIELDS:
            out["properties"][name] = {
                "anyOf": [copy.deepcopy(IMAGE_REF_JSON_SCHEMA), {"type": "null"}],
                "default": None,
                "title": node["properties"][name].get("title", name),
            }
    return out


def recorded_json_schema(cls: type[Message]) -> dict[str, Any]:
    """The JSON schema (draft 2020-12) of ``cls``'s recorded JSON form."""
    schema: dict[str, Any] = _adjust(cls.model_json_schema())
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    return schema


@functools.cache
def json_schema_for(cls: type[Message]) -> ChannelSchema:
    """The MCAP schema of a primary channel of ``cls``: named after ``cls.SCHEMA``, ``jsonschema`` encoded."""
    data = json.dumps(recorded_json_schema(cls), separators=(",", ":"), sort_keys=True).encode()
    return ChannelSchema(name=cls.SCHEMA, encoding=SchemaEncoding.JSONSchema, data=data)
