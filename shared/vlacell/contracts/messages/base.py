"""Message base class, common header, array field types and the schema registry.

Every message on the bus is a frozen pydantic v2 model deriving from :class:`Message`. Each concrete
message class declares a schema name (``SCHEMA``, e.g. ``"vlacell.robot.RobotState"``) and an integer
``VERSION``; :func:`register` puts it into the process-wide registry that the codec uses to decode.

Field conventions:
- units live in field names (``velocity_mps``, ``stamp_ns``, ``timeout_ms``);
- non-finite floats are rejected at construction (``allow_inf_nan=False``): a NaN never gets onto the wire;
- images and large arrays are :data:`NDArray` or ``bytes`` fields; the codec carries them as raw bytes
  behind a typed descriptor (dtype and shape), never as JSON lists, base64 or pickle.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, WithJsonSchema
from pydantic.functional_validators import AfterValidator, PlainValidator

from vlacell.contracts.limits import MAX_SEQ, MAX_STAMP_NS

#: dtypes that may travel as array fields (fixed-size, little-endian on the wire).
WIRE_DTYPES: frozenset[str] = frozenset(
    {"uint8", "uint16", "int16", "int32", "int64", "float32", "float64", "bool"}
)
#: the same as little-endian numpy dtypes, by name (dtype.name is slow on the hot path: compare dtypes)
WIRE_NUMPY_DTYPES: dict[str, np.dtype[Any]] = {name: np.dtype(name).newbyteorder("<") for name in WIRE_DTYPES}
_WIRE_SET = frozenset(WIRE_NUMPY_DTYPES.values())
#: every byte order of every wire dtype -> its name (a dict lookup; ``dtype.name`` costs microseconds per call)
WIRE_NAME_OF: dict[np.dtype[Any], str] = {
    np.dtype(name).newbyteorder(order): name for name in WIRE_DTYPES for order in ("<", ">", "=", "|")
}


class SchemaError(ValueError):
    """A payload names a schema this process cannot read (unknown name or incompatible version)."""


class MessageConfig:
    """Shared pydantic configuration of every wire model (frozen, strict about extras and NaN)."""

    config: ClassVar[ConfigDict] = ConfigDict(
        frozen=True,
        extra="forbid",
        allow_inf_nan=False,
        arbitrary_types_allowed=True,
        validate_default=True,
    )


def _to_ndarray(value: Any) -> np.ndarray[Any, Any]:
    """Accept a numpy array only (lists would hide dtype mistakes); make it read-only."""
    if not isinstance(value, np.ndarray):
        raise ValueError(f"expected a numpy.ndarray, got {type(value).__name__}")
    if value.dtype not in WIRE_NAME_OF:
        raise ValueError(
            f"dtype {value.dtype.name} cannot travel on the wire (allowed: {sorted(WIRE_DTYPES)})"
        )
    arr: np.ndarray[Any, Any] = value
    if arr.dtype.byteorder == ">":
        arr = arr.astype(arr.dtype.newbyteorder("<"))
    if arr.flags.writeable:
        arr = arr.view()
        arr.flags.writeable = False
    return arr


def _ndarray_json_schema() -> dict[str, Any]:
    return {
        "type": "object",
        "description": "raw array carried out of band: dtype, shape and byte range of the blob section",
        "properties": {
            "$blob": {"type": "integer"},
            "dtype": {"type": "string"},
            "shape": {"type": "array", "items": {"type": "integer"}},
        },
    }


#: A read-only numpy array field. The codec writes it as raw bytes with dtype and shape in the header.
NDArray = Annotated[
    np.ndarray[Any, Any],
    PlainValidator(_to_ndarray),
    WithJsonSchema(_ndarray_json_schema()),
]


@dataclass(frozen=True)
class ArraySpec:
    """Constraint on an :data:`NDArray` field: dtype and shape (``None`` in a dimension = any size)."""

    dtype: str | None = None
    shape: tuple[int | None, ...] | None = None

    def __call__(self, value: np.ndarray[Any, Any]) -> np.ndarray[Any, Any]:
        if self.dtype is not None and value.dtype != WIRE_NUMPY_DTYPES.get(self.dtype, self.dtype):
            raise ValueError(f"dtype must be {self.dtype}, got {value.dtype.name}")
        if self.shape is not None:
            ok = value.ndim == len(self.shape) and all(
                want is None or want == got for want, got in zip(self.shape, value.shape, strict=True)
            )
            if not ok:
                raise ValueError(f"shape must be {self.shape}, got {value.shape}")
        return value


def array(dtype: str | None = None, shape: tuple[int | None, ...] | None = None) -> Any:
    """An :data:`NDArray` annotation constrained to ``dtype`` and ``shape``."""
    return Annotated[NDArray, AfterValidator(ArraySpec(dtype, shape))]


class Header(BaseModel):
    """Common header of every message.

    - ``stamp_ns``: when the content was produced (capture, measurement), ns since the Unix epoch.
    - ``seq``: per-publisher sequence number, starts at 0, +1 per message.
    - ``source``: the producing service (or device) name.
    - ``frame_id``: the coordinate frame of spatial content ("" where none applies).
    """

    model_config = MessageConfig.config

    stamp_ns: int = Field(ge=0, le=MAX_STAMP_NS)
    seq: int = Field(ge=0, le=MAX_SEQ)
    source: str = Field(min_length=1, max_length=128)
    frame_id: str = Field(default="", max_length=128)


class Message(BaseModel):
    """Base of every wire message. Subclasses set ``SCHEMA`` and ``VERSION`` and call :func:`register`."""

    model_config = MessageConfig.config

    SCHEMA: ClassVar[str] = ""
    VERSION: ClassVar[int] = 0
    #: older versions whose payloads validate unchanged as this one (the newer version only added fields with
    #: defaults): readers of this version accept them, so recordings made before a bump stay readable; a
    #: reader of an older version still refuses the newer one
    READS_VERSIONS: ClassVar[frozenset[int]] = frozenset()

    header: Header

    def __eq__(self, other: object) -> bool:
        """Field-wise equality; arrays compare by dtype, shape and values (pydantic's default cannot)."""
        if type(other) is not type(self):
            return NotImplemented
        assert isinstance(other, Message)
        return all(_equal(getattr(self, f), getattr(other, f)) for f in type(self).model_fields)

    __hash__ = None  # type: ignore[assignment]  # arrays are unhashable; messages are values, not keys


def _equal(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (
            isinstance(a, np.ndarray)
            and isinstance(b, np.ndarray)
            and a.dtype == b.dtype
            and a.shape == b.shape
            and bool(np.array_equal(a, b))
        )
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    return bool(a == b)


_REGISTRY: dict[str, type[Message]] = {}


def register[M: type[Message]](cls: M) -> M:
    """Class decorator: add a message class to the schema registry.

    Raises ``ValueError`` if the class has no schema name, no positive version, or its name is already taken
    by another class.
    """
    if not cls.SCHEMA or cls.VERSION < 1:
        raise ValueError(f"{cls.__name__} must set SCHEMA and VERSION >= 1 before registering")
    if any(not 1 <= v < cls.VERSION for v in cls.READS_VERSIONS):
        raise ValueError(f"{cls.__name__}.READS_VERSIONS must name versions below {cls.VERSION}")
    existing = _REGISTRY.get(cls.SCHEMA)
    if existing is not None and existing is not cls:
        raise ValueError(f"schema {cls.SCHEMA!r} is already registered by {existing.__qualname__}")
    _REGISTRY[cls.SCHEMA] = cls
    return cls


def lookup(schema: str, version: int) -> type[Message]:
    """The registered class for ``schema`` at ``version``.

    Raises :class:`SchemaError` naming what was asked for and what this process can read.
    """
    cls = _REGISTRY.get(schema)
    if cls is None:
        raise SchemaError(f"unknown schema {schema!r} (known: {', '.join(sorted(_REGISTRY)) or 'none'})")
    check_version(cls, version)
    return cls


def check_version(cls: type[Message], version: int) -> None:
    """Whether a payload of ``cls.SCHEMA`` at ``version`` can be read as ``cls``: its own version or one of its
    :attr:`Message.READS_VERSIONS`. Raises :class:`SchemaError` naming what this process reads."""
    if version != cls.VERSION and version not in cls.READS_VERSIONS:
        readable = ", ".join(f"v{v}" for v in sorted({cls.VERSION, *cls.READS_VERSIONS}))
        raise SchemaError(
            f"incompatible schema version: {cls.SCHEMA} v{version} received, this process reads {readable}"
        )


def registered() -> dict[str, type[Message]]:
    """A copy of the registry: schema name -> class."""
    return dict(_REGISTRY)
