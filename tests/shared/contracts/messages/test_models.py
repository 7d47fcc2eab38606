"""Message models: frozen, strict, units in names, validators that keep nonsense off the wire."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray
from pydantic import ValidationError

from vlacell.contracts.messages import (
    ActionChunk,
    CameraFrame,
    ChunkTiming,
    ControlMode,
    FrameSet,
    Header,
    Observation,
    Ping,
    PixelFormat,
    RobotState,
    TwistCommand,
    register,
)
from vlacell.contracts.messages.base import Message

H = Header(stamp_ns=1, seq=0, source="test")


def test_messages_are_frozen() -> None:
    cmd = TwistCommand(header=H, linear_mps=(0, 0, 0), angular_radps=(0, 0, 0))
    with pytest.raises(ValidationError):
        cmd.timeout_ms = 5


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_floats_never_construct(bad: float) -> None:
    with pytest.raises(ValidationError):
        TwistCommand(header=H, linear_mps=(bad, 0, 0), angular_radps=(0, 0, 0))


@pytest.mark.parametrize(
    ("field", "value"),
    [("stamp_ns", -1), ("seq", -1), ("source", ""), ("source", "x" * 200)],
)
def test_header_limits(field: str, value: Any) -> None:
    with pytest.raises(ValidationError):
        Header(**{"stamp_ns": 0, "seq": 0, "source": "s", field: value})


def test_unknown_fields_are_rejected() -> None:
    with pytest.raises(ValidationError, match="extra"):
        TwistCommand(header=H, linear_mps=(0, 0, 0), angular_radps=(0, 0, 0), velocity=1)


def test_arrays_must_be_numpy_with_a_wire_dtype() -> None:
    with pytest.raises(ValidationError, match="numpy"):
        Ping(header=H, sent_monotonic_ns=0, payload=[1, 2, 3], checksum=0)
    with pytest.raises(ValidationError, match="cannot travel"):
        Ping(header=H, sent_monotonic_ns=0, payload=np.array([1j]), checksum=0)


CAMERA_CASES: list[tuple[str, dict[str, Any], str | None]] = [
    ("rgb ok", {"pixel_format": "rgb8", "pixels": np.zeros((2, 3, 3), np.uint8)}, None),
    ("rgb wrong shape", {"pixel_format": "rgb8", "pixels": np.zeros((3, 2, 3), np.uint8)}, "must be uint8"),
    ("rgb wrong dtype", {"pixel_format": "rgb8", "pixels": np.zeros((2, 3, 3), np.float32)}, "must be uint8"),
    ("rgb without pixels", {"pixel_format": "rgb8", "jpeg": b"\xff\xd8"}, "carry `pixels`"),
    ("jpeg ok", {"pixel_format": "jpeg", "jpeg": b"\xff\xd8rest"}, None),
    ("jpeg not a jpeg", {"pixel_format": "jpeg", "jpeg": b"PNG"}, "SOI"),
    ("jpeg with pixels", {"pixel_format": "jpeg", "jpeg": b"\xff\xd8", "pixels": np.zeros((2, 3, 3), np.uint8)},
     "carry `jpeg`"),
]  # fmt: skip


@pytest.mark.parametrize(
    ("fields", "error"), [(f, e) for _, f, e in CAMERA_CASES], ids=[n for n, _, _ in CAMERA_CASES]
)
def test_camera_frame_pixels_match_format_and_size(fields: dict[str, Any], error: str | None) -> None:
    def make() -> CameraFrame:
        return CameraFrame(header=H, camera="top", width_px=3, height_px=2, **fields)

    if error is None:
        assert make().pixel_format in (PixelFormat.RGB8, PixelFormat.JPEG)
    else:
        with pytest.raises(ValidationError, match=error):
            make()


def _frame(camera: str) -> CameraFrame:
    return CameraFrame(header=H, camera=camera, width_px=1, height_px=1, pixel_format="rgb8",
                       pixels=np.zeros((1, 1, 3), np.uint8))  # fmt: skip


@pytest.mark.parametrize(
    ("frames", "complete", "missing", "error"),
    [
        (("a", "b"), True, {}, None),
        (("a",), False, {"b": "stale: 300 ms"}, None),
        (("a",), True, {"b": "stale"}, "complete exactly when"),
        (("a",), False, {}, "complete exactly when"),
        (("a", "a"), True, {}, "duplicate camera"),
        (("a",), False, {"a": "stale"}, "both present and missing"),
    ],
)
def test_frame_set_never_hides_a_missing_camera(
    frames: tuple[str, ...], complete: bool, missing: dict[str, str], error: str | None
) -> None:
    def make() -> FrameSet:
        return FrameSet(header=H, frames=tuple(_frame(c) for c in frames), complete=complete, missing=missing)

    if error is None:
        assert make().complete is complete
    else:
        with pytest.raises(ValidationError, match=error):
            make()


def _state(quat: tuple[float, float, float, float]) -> RobotState:
    return RobotState(header=H, joint_positions_rad=(0.0,) * 6, joint_velocities_radps=(0.0,) * 6,
                      tcp_position_m=(0, 0, 0), tcp_orientation_xyzw=quat, tcp_linear_mps=(0, 0, 0),
                      tcp_angular_radps=(0, 0, 0), gripper_position_m=0.0, mode=ControlMode.IDLE,
                      applied_linear_mps=(0, 0, 0), applied_angular_radps=(0, 0, 0))  # fmt: skip


@pytest.mark.parametrize(
    ("quat", "error"),
    [
        ((0, 0, 0, 1), None),
        ((0, 1, 0, 0), None),
        ((0, 0, 0, -1), "canonical"),
        ((0, 0, 0, 2), "unit quaternion"),
    ],
)
def test_robot_state_quaternion_is_unit_and_canonical(quat: tuple[float, ...], error: str | None) -> None:
    if error is None:
        assert _state(quat).tcp_orientation_xyzw == quat  # type: ignore[arg-type]
    else:
        with pytest.raises(ValidationError, match=error):
            _state(quat)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("stamps", "actions", "names", "error"),
    [
        (np.arange(3, dtype=np.int64), np.zeros((3, 2), np.float32), ("a", "b"), None),
        (np.arange(2, dtype=np.int64), np.zeros((3, 2), np.float32), ("a", "b"), "as many target stamps"),
        (np.arange(3, dtype=np.int64), np.zeros((3, 2), np.float32), ("a",), "2 dimensions but 1 names"),
        (np.array([0, 2, 1], np.int64), np.zeros((3, 1), np.float32), ("a",), "strictly increasing"),
        (np.arange(1, dtype=np.int64), np.full((1, 1), np.nan, np.float32), ("a",), "finite"),
        (np.arange(1, dtype=np.int32), np.zeros((1, 1), np.float32), ("a",), "dtype must be int64"),
        (np.arange(1, dtype=np.int64), np.zeros((1, 1), np.float64), ("a",), "dtype must be float32"),
        (np.arange(1, dtype=np.int64), np.zeros(1, np.float32), ("a",), "shape must be"),
    ],
)
def test_action_chunk_shapes_stamps_and_values(
    stamps: NDArray[Any], actions: NDArray[Any], names: tuple[str, ...], error: str | None
) -> None:
    def make() -> ActionChunk:
        return ActionChunk(header=H, observation_stamp_ns=0, action_names=names, target_stamps_ns=stamps,
                           actions=actions)  # fmt: skip

    if error is None:
        assert make().actions.shape == (3, 2)
    else:
        with pytest.raises(ValidationError, match=error):
            make()


@pytest.mark.parametrize(
    ("observation", "start", "end", "error"),
    [
        (10, 10, 10, None),  # an instant inference (the scripted expert's, on a coarse clock)
        (10, 12, 20, None),
        (10, 9, 20, "observation <= inference start <= inference end"),
        (10, 12, 11, "observation <= inference start <= inference end"),
        (-1, 12, 20, "greater than or equal to 0"),
    ],
)
def test_chunk_timing_runs_in_chain_order(observation: int, start: int, end: int, error: str | None) -> None:
    def make() -> ChunkTiming:
        return ChunkTiming(frameset_stamp_ns=5, observation_ns=observation, inference_start_ns=start,
                           inference_end_ns=end)  # fmt: skip

    if error is None:
        assert make().request_ns is None
    else:
        with pytest.raises(ValidationError, match=error):
            make()


def test_observation_state_matches_names_and_is_finite() -> None:
    fs = FrameSet(header=H, frames=(_frame("a"),), complete=True)
    Observation(header=H, frames=fs, state_names=("x",), state=np.zeros(1, np.float32))
    with pytest.raises(ValidationError, match="names"):
        Observation(header=H, frames=fs, state_names=("x", "y"), state=np.zeros(1, np.float32))
    with pytest.raises(ValidationError, match="finite"):
        Observation(header=H, frames=fs, state_names=("x",), state=np.full(1, np.inf, np.float32))


def test_register_refuses_nameless_and_clashing_schemas() -> None:
    class Nameless(Message):
        pass

    with pytest.raises(ValueError, match="SCHEMA"):
        register(Nameless)

    class Clash(Message):
        SCHEMA = "vlacell.diag.Ping"
        VERSION = 1

    with pytest.raises(ValueError, match="already registered"):
        register(Clash)


def test_equality_compares_array_contents() -> None:
    a = Ping(header=H, sent_monotonic_ns=0, payload=np.arange(4, dtype=np.uint8), checksum=0)
    b = Ping(header=H, sent_monotonic_ns=0, payload=np.arange(4, dtype=np.uint8), checksum=0)
    c = Ping(header=H, sent_monotonic_ns=0, payload=np.arange(4, dtype=np.uint16), checksum=0)
    assert a == b and a != c
