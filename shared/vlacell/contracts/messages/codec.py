"""The wire codec: message <-> bytes + Zenoh encoding string.

Payload layout (all integers little-endian)::

    0      4 bytes   magic b"VLC" + wire format version (1)
    4      u32       length N of the JSON body
    8      N bytes   UTF-8 JSON: {"blobs": [[offset, nbytes], ...], "body": {...fields...}}
    B      ...       blob section, B = 8 + N rounded up to a multiple of 8: raw array / bytes fields,
                     each starting on an 8-byte boundary

Array fields appear in the body as ``{"$blob": i, "dtype": "uint8", "shape": [256, 256, 3]}`` and bytes
fields as ``{"$bytes": i}``; ``i`` indexes ``blobs``, whose offsets count from the start of the blob section.
Decoding views arrays straight out of the received buffer (no copy) and makes them read-only.

The schema name and version travel in the Zenoh encoding: ``application/x-vlacell;<schema>/<version>``.
:func:`decode` checks it before touching the payload. Pure functions, thread-safe.

Bounds (:mod:`vlacell.contracts.limits`), each a :class:`DecodeError`: the body nests at most ``MAX_NESTING``
(32) levels, carries at most ``MAX_BLOBS`` (256) blobs, and every integer fits int64; the models then bound
their own fields (stamps below 2**62, chunk length and horizon, image sizes, speeds).
"""

from __future__ import annotations

import json
import math
import struct
from enum import Enum
from typing import Any

import numpy as np
from pydantic import BaseModel, ValidationError

from vlacell.contracts.limits import MAX_BLOBS, MAX_NESTING
from vlacell.contracts.messages.base import WIRE_NUMPY_DTYPES, Message, SchemaError, lookup

MAGIC = b"VLC\x01"
MIME = "application/x-vlacell"
_PREFIX = struct.Struct("<4sI")
_ALIGN = 8
MAX_INT = 2**63 - 1


class DecodeError(ValueError):
    """A payload is malformed: bad framing, bad JSON, bad blob reference, or it fails model validation."""


def encoding_of(cls: type[Message]) -> str:
    """The Zenoh encoding string of a message class, e.g. ``application/x-vlacell;vlacell.robot.RobotState/2``."""
    return f"{MIME};{cls.SCHEMA}/{cls.VERSION}"


def parse_encoding(encoding: str) -> tuple[str, int]:
    """Split an encoding string into (schema name, version). Raises :class:`SchemaError` if it is not ours."""
    mime, sep, schema = encoding.partition(";")
    if mime != MIME or not sep:
        raise SchemaError(
            f"not a vlacell payload (encoding {encoding!r}, expected {MIME};<schema>/<version>)"
        )
    name, sep, version = schema.rpartition("/")
    if not sep or not name or not version.isdigit():
        raise SchemaError(f"malformed schema in encoding {encoding!r}: expected <schema>/<version>")
    return name, int(version)


_SCALARS = (int, float, str, bool, type(None))


def _dump(value: Any, blobs: list[memoryview]) -> Any:
    """JSON-able body of ``value``; arrays and bytes are appended to ``blobs`` and replaced by descriptors.

    Hot path (every publish): dispatches on the exact type first; a model's ``__dict__`` holds its fields.
    """
    kind = type(value)
    if kind in _SCALARS:
        return value
    if isinstance(value, BaseModel):
        return {name: _dump(field, blobs) for name, field in value.__dict__.items()}
    if kind is np.ndarray:
        arr = np.ascontiguousarray(value)
        blobs.append(memoryview(arr).cast("B") if arr.size else memoryview(b""))
        return {"$blob": len(blobs) - 1, "dtype": arr.dtype.name, "shape": list(arr.shape)}
    if kind is tuple or kind is list:
        return [_dump(v, blobs) for v in value]
    if kind is bytes or kind is bytearray or kind is memoryview:
        blobs.append(memoryview(value).cast("B"))
        return {"$bytes": len(blobs) - 1}
    if isinstance(value, Enum):
        return value.value
    if kind is dict:
        return {str(k): _dump(v, blobs) for k, v in value.items()}
    return value


def _align(n: int) -> int:
    return n + (-n % _ALIGN)


def encode(message: Message) -> bytes:
    """Serialise ``message`` to the wire layout. Raises ``TypeError``/``ValueError`` for unserialisable fields."""
    blobs: list[memoryview] = []
    body = _dump(message, blobs)
    table: list[list[int]] = []
    offset = 0
    for blob in blobs:
        offset = _align(offset)
        table.append([offset, blob.nbytes])
        offset += blob.nbytes
    header = json.dumps({"blobs": table, "body": body}, separators=(",", ":"), allow_nan=False).encode()
    head_len = _PREFIX.size + len(header)
    parts: list[bytes | memoryview] = [_PREFIX.pack(MAGIC, len(header)), header]
    cursor = -(_align(head_len) - head_len)  # padding before the blob section, as a negative offset
    for (blob_offset, _), blob in zip(table, blobs, strict=True):
        if blob_offset > cursor:
            parts.append(bytes(blob_offset - cursor))
        parts.append(blob)
        cursor = blob_offset + blob.nbytes
    return b"".join(parts)


def _load(value: Any, buf: memoryview, table: list[tuple[int, int]], depth: int = 0) -> Any:
    if depth > MAX_NESTING:
        raise DecodeError(f"JSON body nests deeper than {MAX_NESTING} levels")
    if isinstance(value, dict):
        if "$blob" in value:
            offset, nbytes = _blob(value["$blob"], table)
            dt = WIRE_NUMPY_DTYPES.get(value.get("dtype"))  # type: ignore[arg-type]
            shape = value.get("shape")
            if dt is None or not isinstance(shape, list) or not all(type(n) is int and n >= 0 for n in shape):
                raise DecodeError(f"bad array descriptor {value!r}")
            count = math.prod(shape)
            if count * dt.itemsize != nbytes:
                raise DecodeError(f"array descriptor {shape} x {dt.name} does not match its {nbytes} bytes")
            arr = np.frombuffer(buf, dtype=dt, count=count, offset=offset).reshape(shape)
            arr.flags.writeable = False
            return arr
        if "$bytes" in value:
            offset, nbytes = _blob(value["$bytes"], table)
            return bytes(buf[offset : offset + nbytes])
        return {k: _load(v, buf, table, depth + 1) for k, v in value.items()}
    if isinstance(value, list):
        return [_load(v, buf, table, depth + 1) for v in value]
    if type(value) is int and not -MAX_INT <= value <= MAX_INT:
        raise DecodeError(f"integer {str(value)[:20]}... is outside the int64 range")
    return value


def _blob(index: Any, table: list[tuple[int, int]]) -> tuple[int, int]:
    if not isinstance(index, int) or not 0 <= index < len(table):
        raise DecodeError(f"blob reference {index!r} out of range (payload has {len(table)})")
    return table[index]


def decode_as[M: Message](cls: type[M], payload: bytes | bytearray | memoryview) -> M:
    """Parse a payload known to hold ``cls``. Raises :class:`DecodeError` with the reason if it is malformed."""
    buf = memoryview(payload).cast("B")
    if buf.nbytes < _PREFIX.size:
        raise DecodeError(f"payload of {buf.nbytes} bytes is shorter than the {_PREFIX.size}-byte prefix")
    magic, length = _PREFIX.unpack_from(buf)
    if magic != MAGIC:
        raise DecodeError(f"bad magic {bytes(magic)!r} (expected {MAGIC!r})")
    if _PREFIX.size + length > buf.nbytes:
        raise DecodeError(f"JSON body of {length} bytes runs past the {buf.nbytes}-byte payload")
    try:
        doc = json.loads(bytes(buf[_PREFIX.size : _PREFIX.size + length]))
    except RecursionError as exc:  # a body nested thousands deep
        raise DecodeError("JSON body nests too deep to read") from exc
    except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError, an integer of thousands of digits
        raise DecodeError(f"JSON body unreadable: {str(exc)[:200]}") from exc
    if not isinstance(doc, dict) or not isinstance(doc.get("blobs"), list) or "body" not in doc:
        raise DecodeError("JSON body lacks 'blobs' and 'body'")
    if len(doc["blobs"]) > MAX_BLOBS:
        raise DecodeError(f"{len(doc['blobs'])} blobs (at most {MAX_BLOBS})")
    section = _align(_PREFIX.size + length)
    table: list[tuple[int, int]] = []
    for entry in doc["blobs"]:
        ok = isinstance(entry, list) and len(entry) == 2 and all(isinstance(x, int) and x >= 0 for x in entry)
        if not ok or section + entry[0] + entry[1] > buf.nbytes:
            raise DecodeError(f"blob table entry {entry!r} is invalid for a {buf.nbytes}-byte payload")
        table.append((section + entry[0], entry[1]))
    body = _load(doc["body"], buf, table)
    try:
        return cls.model_validate(body)
    except ValidationError as exc:
        raise DecodeError(f"{cls.SCHEMA} v{cls.VERSION} failed validation: {exc}") from exc
    except RecursionError as exc:
        raise DecodeError(f"{cls.SCHEMA} v{cls.VERSION}: the body nests too deep to validate") from exc


def peek_header(payload: bytes | bytearray | memoryview) -> tuple[str, int, int]:
    """``(source, seq, stamp_ns)`` of a payload's header, read from the JSON body alone (no blob, no model
    validation: what the recorder needs to count a publisher's gaps). Raises :class:`DecodeError` when the
    framing or the header is malformed."""
    buf = memoryview(payload).cast("B")
    if buf.nbytes < _PREFIX.size:
        raise DecodeError(f"payload of {buf.nbytes} bytes is shorter than the {_PREFIX.size}-byte prefix")
    magic, length = _PREFIX.unpack_from(buf)
    if magic != MAGIC or _PREFIX.size + length > buf.nbytes:
        raise DecodeError("not a vlacell payload (bad magic or body length)")
    try:
        doc = json.loads(bytes(buf[_PREFIX.size : _PREFIX.size + length]))
        header = doc["body"]["header"]
        source, seq, stamp = header["source"], header["seq"], header["stamp_ns"]
    except (ValueError, KeyError, TypeError, RecursionError) as exc:
        raise DecodeError(f"no readable header: {str(exc)[:200]}") from exc
    if not isinstance(source, str) or type(seq) is not int or type(stamp) is not int:
        raise DecodeError("header fields of the wrong type")
    return source, seq, stamp


def decode(payload: bytes | bytearray | memoryview, encoding: str) -> Message:
    """Parse a payload whose class is named by its encoding.

    Raises :class:`SchemaError` (unknown or incompatible schema) or :class:`DecodeError` (malformed payload).
    """
    name, version = parse_encoding(encoding)
    return decode_as(lookup(name, version), payload)
