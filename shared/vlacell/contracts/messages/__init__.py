"""Wire messages of the cell: frozen pydantic models with a common header and a versioned schema name.

Importing this package registers every message class, so :func:`vlacell.contracts.messages.codec.decode` can read
anything the cell publishes.
"""

from vlacell.contracts.messages.base import (
    ArraySpec,
    Header,
    Message,
    NDArray,
    SchemaError,
    array,
    check_version,
    lookup,
    register,
    registered,
)
from vlacell.contracts.messages.camera import CameraFrame, FrameSet, PixelFormat
from vlacell.contracts.messages.clock import ClockTick
from vlacell.contracts.messages.codec import (
    DecodeError,
    decode,
    decode_as,
    encode,
    encoding_of,
    parse_encoding,
    peek_header,
)
from vlacell.contracts.messages.diag import Ping
from vlacell.contracts.messages.episode import EpisodeEvent, EpisodeEventKind, Outcome
from vlacell.contracts.messages.policy import ActionChunk, ChunkTiming, Observation
from vlacell.contracts.messages.robot import (
    ChunkRequest,
    ControlAuthority,
    ControlMode,
    EstopCommand,
    GripperCommand,
    JointCommand,
    PoseCommand,
    RobotInfo,
    RobotState,
    TwistCommand,
)
from vlacell.contracts.messages.sim import ObjectPose, SceneState, TaskStatus

__all__ = [
    "ActionChunk",
    "ArraySpec",
    "CameraFrame",
    "ChunkRequest",
    "ChunkTiming",
    "ClockTick",
    "ControlAuthority",
    "ControlMode",
    "DecodeError",
    "EpisodeEvent",
    "EpisodeEventKind",
    "EstopCommand",
    "FrameSet",
    "GripperCommand",
    "Header",
    "JointCommand",
    "Message",
    "NDArray",
    "ObjectPose",
    "Observation",
    "Outcome",
    "Ping",
    "PixelFormat",
    "PoseCommand",
    "RobotInfo",
    "RobotState",
    "SceneState",
    "SchemaError",
    "TaskStatus",
    "TwistCommand",
    "array",
    "check_version",
    "decode",
    "decode_as",
    "encode",
    "encoding_of",
    "lookup",
    "parse_encoding",
    "peek_header",
    "register",
    "registered",
]
