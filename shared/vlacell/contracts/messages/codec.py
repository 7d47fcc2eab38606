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

Lifetime of those views: each decoded array's ``base`` chain ends at the payload object, so the buffer lives
as long as any array viewing it, whatever happens to the message or the caller's reference (no view can
outlive its memory). The bus hands :func:`decode` immutable ``bytes``, so the views never change under their
reader. A caller that decodes a ``bytearray`` (or a writable memoryview) must not modify it while arrays
decoded from it are in use; copy the array (``np.array(view)``) to keep a value past such a change.

The schema name and version travel in the Zenoh encoding: ``application/x-vlacell;<schema>/<version>``.
:func:`decode` checks it before touching the payload. Pure functions, thread-safe.

Bounds (:mod:`vlacell.contracts.limits`), each a :class:`DecodeError`: the body nests at most ``MAX_NESTING``
(32) levels, carries at most ``MAX_BLOBS`` (256) blobs, and every integer fits int64 (an integral number past
it is refused also when the JSON parser read it as a float, as orjson does beyond 64 bits); NaN and Infinity
never parse and never encode; the models then bound their own fields (stamps below 2**62, chunk length and
horizon, image sizes, speeds).

The JSON body is read and written by orjson: read straight out of the received buffer, no copy.
"""

from __future__ import annotations

import math
import struct
from enum import Enum
from typing import Any

import numpy as np
import orjson
from pydantic import BaseModel, ValidationError

from vlacell.contracts.limits import MAX_BLOBS, MAX_NESTING
from vlacell.contracts.messages.base import WIRE_NAME_OF, WIRE_NUMPY_DTYPES, Message, SchemaError, lookup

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


#: scalars a body holds as they are (floats are checked for finiteness on the way: a NaN never goes out)
_PLAIN = (int, str, bool, type(None))


def _dump(value: Any, blobs: list[memoryview]) -> Any:
    """JSON-able body of ``value``; arrays and bytes are appended to ``blobs`` and replaced by descriptors.

    Hot path (every publish): dispatches on the exact type first, and takes a model's or a sequence's plain
    scalars inline (one call per container, not per field); a model's ``__dict__`` holds its fields. Raises
    ``ValueError`` for a non-finite float (the models refuse them; this catches one built without validation).
    """
    kind = type(value)
    if kind in _PLAIN:
        return value
    if kind is float:
        if not math.isfinite(value):
            raise ValueError(f"{value} cannot travel: the wire carries finite floats only")
        return value
    if isinstance(value, BaseModel):
        return {k: v if type(v) in _PLAIN else _dump(v, blobs) for k, v in value.__dict__.items()}
    if kind is np.ndarray:
        arr = np.ascontiguousarray(value)
        blobs.append(memoryview(arr).cast("B") if arr.size else memoryview(b""))
        return {
            "$blob": len(blobs) - 1,
            "dtype": WIRE_NAME_OF.get(arr.dtype) or arr.dtype.name,
            "shape": list(arr.shape),
        }
    if kind is tuple or kind is list:
        return [v if type(v) in _PLAIN else _dump(v, blobs) for v in value]
    if kind is bytes or kind is bytearray or kind is memoryview:
        blobs.append(memoryview(value).cast("B"))
        return {"$bytes": len(blobs) - 1}
    if isinstance(value, Enum):
        return _dump(value.value, blobs)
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
    try:
        header = orjson.dumps({"blobs": table, "body": body})
    except orjson.JSONEncodeError as exc:  # an integer beyond 64 bits, a type JSON has no form for
        raise TypeError(f"cannot encode {message.SCHEMA}: {exc}") from exc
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
    """The body with blob descriptors replaced by arrays / bytes; checks nesting and the int64 range.

    Hot path (every message received): one call per JSON object or array, whose scalars are checked inline
    (JSON gives exact types: str, bool, None, int, float, dict, list). The object and array loops are written
    out twice on purpose: a shared helper measured 6-18 % slower decodes (``benchmarks/codec.py``).
    """
    kind = type(value)
    if kind is dict:
        if depth > MAX_NESTING:
            raise DecodeError(f"JSON body nests deeper than {MAX_NESTING} levels")
        if "$blob" in value:
            return _array(value, buf, table)
        if "$bytes" in value:
            offset, nbytes = _blob(value["$bytes"], table)
            return bytes(buf[offset : offset + nbytes])
        out: dict[str, Any] = {}
        for key, item in value.items():
            t = type(item)
            if t is dict or t is list:
                item = _load(item, buf, table, depth + 1)
            elif (t is int or t is float) and not -MAX_INT <= item <= MAX_INT:
                _out_of_range(item)
            out[key] = item
        return out
    if kind is list:
        if depth > MAX_NESTING:
            raise DecodeError(f"JSON body nests deeper than {MAX_NESTING} levels")
        items: list[Any] = []
        for item in value:
            t = type(item)
            if t is dict or t is list:
                item = _load(item, buf, table, depth + 1)
            elif (t is int or t is float) and not -MAX_INT <= item <= MAX_INT:
                _out_of_range(item)
            items.append(item)
        return items
    if (kind is int or kind is float) and not -MAX_INT <= value <= MAX_INT:
        _out_of_range(value)
    return value


def _out_of_range(number: float) -> None:
    """Raise for an integer past int64; a float that large is refused only when integral, since the JSON
    parser reads an integer past 64 bits as a float (a big non-integral float is an ordinary value)."""
    if type(number) is int:
        raise DecodeError(f"integer {str(number)[:20]}... is outside the int64 range")
    if number.is_integer():
        raise DecodeError(f"number {number:.3g} is outside the int64 range")


def _array(value: dict[str, Any], buf: memoryview, table: list[tuple[int, int]]) -> np.ndarray[Any, Any]:
    """A read-only view of the blob a ``{"$blob": i, "dtype": ..., "shape": [...]}`` descriptor names, checked
    against its byte count. Raises :class:`DecodeError` for a bad descriptor."""
    offset, nbytes = _blob(value["$blob"], table)
    name = value.get("dtype")
    dt = WIRE_NUMPY_DTYPES.get(name) if type(name) is str else None  # a list would not even hash
    shape = value.get("shape")
    if dt is None or type(shape) is not list or not all(type(n) is int and n >= 0 for n in shape):
        raise DecodeError(f"bad array descriptor {value!r}")
    count = math.prod(shape)
    if count * dt.itemsize != nbytes:
        raise DecodeError(f"array descriptor {shape} x {dt.name} does not match its {nbytes} bytes")
    arr = np.frombuffer(buf, dtype=dt, count=count, offset=offset).reshape(shape)
    arr.flags.writeable = False
    return arr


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
        doc = orjson.loads(buf[_PREFIX.size : _PREFIX.size + length])  # straight from the buffer: no copy
    except orjson.JSONDecodeError as exc:  # bad JSON or UTF-8, NaN / Infinity, nesting past 1024 levels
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
        doc = orjson.loads(buf[_PREFIX.size : _PREFIX.size + length])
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
