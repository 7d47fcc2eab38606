"""The topic table: every key expression of the cell, its message type and its QoS, in one place.

Key expressions are ``vlacell/<cell>/<path>``; a path may hold ``{placeholders}`` (e.g. the camera name of a
device stream) that :meth:`Topic.key` fills in. No code outside this module builds key expressions: services
take a :class:`Topic` from :data:`TOPICS` and ask it for its key.

Each row is also a typed module constant (``ROBOT_STATE: Topic[RobotState]``), so ``bus.publisher(ROBOT_STATE)`` is
checked by mypy; :func:`topic` looks a row up by name for tools.

QoS has two halves:
- the *publisher* side, handed to Zenoh: congestion control (DROP may lose a message under load, BLOCK waits),
  priority, express (skip batching);
- the *subscriber* side, applied by the bus's bridge: ``LATEST`` keeps only the newest ``depth`` messages
  (drop oldest, never blocks Zenoh) for streams, ``LOSSLESS`` queues up to ``depth`` and applies backpressure
  for commands and recording.
"""

from __future__ import annotations

import fnmatch
import re
import string
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from vlacell.contracts.limits import MAX_CHUNK_PAYLOAD_BYTES, MAX_COMMAND_PAYLOAD_BYTES, MAX_PAYLOAD_BYTES
from vlacell.contracts.messages import (
    ActionChunk,
    CameraFrame,
    ChunkRequest,
    ClockTick,
    EpisodeEvent,
    EstopCommand,
    FrameSet,
    GripperCommand,
    JointCommand,
    Message,
    Observation,
    Ping,
    PoseCommand,
    RobotInfo,
    RobotState,
    SceneState,
    TaskStatus,
    TwistCommand,
)

ROOT = "vlacell"
_CHUNK = re.compile(r"^[A-Za-z0-9_\-]+$")


class Delivery(StrEnum):
    """Subscriber-side queueing: newest-wins for streams, lossless for commands and recording."""

    LATEST = "latest"
    LOSSLESS = "lossless"


class Congestion(StrEnum):
    """Publisher-side behaviour when Zenoh's transmission queue is full."""

    DROP = "drop"
    BLOCK = "block"


class Priority(StrEnum):
    """Zenoh priority classes, highest first."""

    REAL_TIME = "real_time"
    INTERACTIVE_HIGH = "interactive_high"
    INTERACTIVE_LOW = "interactive_low"
    DATA_HIGH = "data_high"
    DATA = "data"
    DATA_LOW = "data_low"
    BACKGROUND = "background"


@dataclass(frozen=True)
class QoS:
    """Delivery guarantees of a topic (see the module docstring)."""

    delivery: Delivery
    depth: int
    congestion: Congestion
    priority: Priority
    express: bool


STREAM = QoS(Delivery.LATEST, depth=1, congestion=Congestion.DROP, priority=Priority.DATA, express=False)
CONTROL_STREAM = QoS(
    Delivery.LATEST, depth=1, congestion=Congestion.DROP, priority=Priority.REAL_TIME, express=True
)
COMMAND = QoS(
    Delivery.LOSSLESS, depth=64, congestion=Congestion.BLOCK, priority=Priority.REAL_TIME, express=True
)
#: what a tool republishing recorded payloads uses (replay): lossless, at the default priority
REPLAY = QoS(Delivery.LOSSLESS, depth=64, congestion=Congestion.BLOCK, priority=Priority.DATA, express=False)
EVENT = QoS(
    Delivery.LOSSLESS, depth=64, congestion=Congestion.BLOCK, priority=Priority.INTERACTIVE_HIGH, express=True
)


def validate_cell(cell: str) -> str:
    """Return ``cell`` if it is a usable single key-expression chunk, else raise ``ValueError``."""
    if not _CHUNK.match(cell):
        raise ValueError(f"cell name {cell!r} must be one chunk of letters, digits, '_' or '-'")
    return cell


@dataclass(frozen=True)
class Topic[M: Message]:
    """One row of the topic table; ``M`` is the message type it carries."""

    name: str
    path: str
    message: type[M]
    qos: QoS
    description: str
    #: the largest payload a subscriber accepts (bytes); a larger one is refused unread
    max_bytes: int = MAX_PAYLOAD_BYTES
    #: the identities (services and tools, :data:`IDENTITIES`) that publish it; ``*``: anyone
    publishers: frozenset[str] = frozenset()
    #: ... and that subscribe to it (besides the recorder, which records the whole cell)
    subscribers: frozenset[str] = frozenset()

    @property
    def placeholders(self) -> tuple[str, ...]:
        """The ``{names}`` in the path, in order."""
        return tuple(field for _, field, _, _ in string.Formatter().parse(self.path) if field)

    def key(self, cell: str, **params: str) -> str:
        """The concrete key expression for ``cell``; every placeholder must be given.

        Raises ``ValueError`` for a bad cell name, a missing or unexpected placeholder, or a value that is not a
        single key-expression chunk (wildcards are not allowed here: use :meth:`pattern` to subscribe to all).
        """
        validate_cell(cell)
        wanted = set(self.placeholders)
        if set(params) != wanted:
            raise ValueError(f"topic {self.name} needs {sorted(wanted)}, got {sorted(params)}")
        for name, value in params.items():
            if not _CHUNK.match(value):
                raise ValueError(f"{name}={value!r} must be one chunk of letters, digits, '_' or '-'")
        return f"{ROOT}/{cell}/{self.path.format(**params)}"

    def pattern(self, cell: str) -> str:
        """A key expression matching every instance of this topic in ``cell`` (placeholders become ``*``)."""
        validate_cell(cell)
        return f"{ROOT}/{cell}/{self.path.format(**dict.fromkeys(self.placeholders, '*'))}"


def cell_pattern(cell: str) -> str:
    """A key expression matching every topic of ``cell`` (what the recorder subscribes to)."""
    return f"{ROOT}/{validate_cell(cell)}/**"


def cell_key(cell: str, relative: str) -> str:
    """``relative`` (a key expression below the cell, e.g. ``camera/**``) prefixed with ``cell``'s root."""
    return f"{ROOT}/{validate_cell(cell)}/{relative.lstrip('/')}"


def liveliness_key(cell: str, service: str, instance: str) -> str:
    """The liveliness token key of one running service instance."""
    for part in (service, instance):
        if not _CHUNK.match(part):
            raise ValueError(f"{part!r} must be one chunk of letters, digits, '_' or '-'")
    return f"{ROOT}/{validate_cell(cell)}/@alive/{service}/{instance}"


def liveliness_pattern(cell: str) -> str:
    """A key expression matching every liveliness token of ``cell``."""
    return f"{ROOT}/{validate_cell(cell)}/@alive/**"


def _chunk_matches(pattern: str, chunk: str) -> bool:
    if pattern == "*":
        return True
    if "$*" in pattern:
        return fnmatch.fnmatchcase(chunk, pattern.replace("$*", "*"))  # ``$*``: any part of one chunk
    return pattern == chunk


def key_matches(pattern: str, key: str) -> bool:
    """Whether the concrete ``key`` (no wildcards) is one of the keys ``pattern`` names.

    Zenoh's key-expression rules: chunks are separated by ``/``; ``*`` is exactly one chunk, ``**`` zero or more
    chunks, ``$*`` any part of one chunk. Pure; the in-memory bus and key filters use it, Zenoh does the same
    matching on the network.
    """
    pat, parts = pattern.split("/"), key.split("/")

    def match(i: int, j: int) -> bool:
        while i < len(pat):
            if pat[i] == "**":
                return any(match(i + 1, k) for k in range(j, len(parts) + 1))
            if j >= len(parts) or not _chunk_matches(pat[i], parts[j]):
                return False
            i, j = i + 1, j + 1
        return j == len(parts)

    return match(0, 0)


class KeyFilter:
    """Include / exclude key expressions (the recorder's and replay's topic filters); the decision is cached
    per concrete key. Thread-safe (dict writes are atomic and idempotent)."""

    def __init__(self, include: list[str], exclude: list[str]) -> None:
        self._include = list(include)
        self._exclude = list(exclude)
        self._cache: dict[str, bool] = {}

    def __call__(self, key: str) -> bool:
        hit = self._cache.get(key)
        if hit is None:
            included = not self._include or any(key_matches(p, key) for p in self._include)
            hit = included and not any(key_matches(p, key) for p in self._exclude)
            self._cache[key] = hit
        return hit


#: who may be on the cell's bus: the services, the operator's tools (teleop), and the tools that stand in for
#: a service (replay republishes recordings; the evaluator plays recorder and robot for a replayed policy; eval and
#: demo score twin episodes; bus-check and echo test the links; status only watches who is alive); ``device`` is a
#: networked camera publishing its own frames. Each names its bus session so, and it is the common name of its
#: certificate on the secure path (``vlacell security init``; the router's access control, ``vlacell.core.acl``).
IDENTITIES: frozenset[str] = frozenset(
    {"robot", "camera", "policy", "recorder", "console", "teleop", "replay", "evaluator", "eval", "demo",
     "bus-check", "echo", "device", "status"}
)  # fmt: skip
ANYONE = "*"


def _who(*names: str) -> frozenset[str]:
    unknown = set(names) - IDENTITIES - {ANYONE}
    if unknown:
        raise ValueError(f"unknown identities {sorted(unknown)} (known: {sorted(IDENTITIES)})")
    return frozenset(names)


def _table(*topics: Topic[Any]) -> dict[str, Topic[Any]]:
    names = [t.name for t in topics]
    paths = [t.path for t in topics]
    if len(set(names)) != len(names) or len(set(paths)) != len(paths):
        raise ValueError("topic names and paths must be unique")
    return {t.name: t for t in topics}


CAMERA_DEVICE: Topic[CameraFrame] = Topic(
    "camera.device",
    "camera/device/{camera}",
    CameraFrame,
    STREAM,
    "raw frames of one camera device (the twin's renderer or a networked camera), consumed by the camera service",
    publishers=_who("robot", "device", "replay"),
    subscribers=_who("camera"),
)
CAMERA_FRAMES: Topic[FrameSet] = Topic(
    "camera.frames",
    "camera/frames",
    FrameSet,
    STREAM,
    "synchronised frame set of all cameras, published by the camera service at its output rate",
    publishers=_who("camera", "replay"),
    subscribers=_who("policy"),
)
ROBOT_STATE: Topic[RobotState] = Topic(
    "robot.state",
    "robot/state",
    RobotState,
    CONTROL_STREAM,
    "measured joints, TCP pose, gripper, mode and safety status at the control rate",
    publishers=_who("robot", "replay"),
    subscribers=_who("policy", "console", "teleop", "eval"),
)
ROBOT_TWIST: Topic[TwistCommand] = Topic(
    "robot.twist",
    "robot/command/twist",
    TwistCommand,
    COMMAND,
    "Cartesian twist (+ optional gripper) commands: teleop (the console, vlacell teleop), tools; applied only "
    "while the robot gives teleop the arm",
    max_bytes=MAX_COMMAND_PAYLOAD_BYTES,
    publishers=_who("console", "teleop"),
    subscribers=_who("robot"),
)
ROBOT_POSE: Topic[PoseCommand] = Topic(
    "robot.pose",
    "robot/command/pose",
    PoseCommand,
    COMMAND,
    "Cartesian pose targets",
    MAX_COMMAND_PAYLOAD_BYTES,
    publishers=_who("teleop"),
    subscribers=_who("robot"),
)
ROBOT_JOINT: Topic[JointCommand] = Topic(
    "robot.joint",
    "robot/command/joint",
    JointCommand,
    COMMAND,
    "joint position targets",
    MAX_COMMAND_PAYLOAD_BYTES,
    publishers=_who("teleop"),
    subscribers=_who("robot"),
)
ROBOT_GRIPPER: Topic[GripperCommand] = Topic(
    "robot.gripper",
    "robot/command/gripper",
    GripperCommand,
    COMMAND,
    "gripper opening targets",
    MAX_COMMAND_PAYLOAD_BYTES,
    publishers=_who("teleop"),
    subscribers=_who("robot"),
)
ROBOT_ESTOP: Topic[EstopCommand] = Topic(
    "robot.estop",
    "robot/command/estop",
    EstopCommand,
    COMMAND,
    "latch the e-stop: anyone may send it; the robot acts on it ahead of everything queued",
    MAX_COMMAND_PAYLOAD_BYTES,
    publishers=_who(ANYONE),
    subscribers=_who("robot"),
)
ROBOT_CHUNK_REQUEST: Topic[ChunkRequest] = Topic(
    "robot.chunk_request",
    "robot/chunk_request",
    ChunkRequest,
    EVENT,
    "the robot's action executor asks the policy for a new chunk (queue below the threshold)",
    MAX_COMMAND_PAYLOAD_BYTES,
    publishers=_who("robot", "evaluator"),
    subscribers=_who("policy"),
)
ROBOT_INFO: Topic[RobotInfo] = Topic(
    "robot.info",
    "robot/info",
    RobotInfo,
    EVENT,
    "what the robot is and how it scales normalised actions (about 1 Hz and at every episode start)",
    MAX_COMMAND_PAYLOAD_BYTES,
    publishers=_who("robot", "replay"),
    subscribers=_who("policy", "console", "teleop"),
)
SIM_SCENE: Topic[SceneState] = Topic(
    "sim.scene",
    "sim/scene",
    SceneState,
    STREAM,
    "twin only: ground-truth object poses (privileged: for the scripted expert, evaluation, recording)",
    publishers=_who("robot", "replay"),
    subscribers=_who("policy", "eval", "demo"),
)
SIM_TASK: Topic[TaskStatus] = Topic(
    "sim.task",
    "sim/task",
    TaskStatus,
    STREAM,
    "twin only: task success signals (grasped, in box)",
    publishers=_who("robot", "replay"),
    subscribers=_who("eval", "demo"),
)
POLICY_ACTIONS: Topic[ActionChunk] = Topic(
    "policy.actions",
    "policy/actions",
    ActionChunk,
    COMMAND,
    "action chunks from the policy service, with the observation stamp and per-step target times",
    MAX_CHUNK_PAYLOAD_BYTES,
    publishers=_who("policy"),
    subscribers=_who("robot", "evaluator"),
)
POLICY_OBSERVATIONS: Topic[Observation] = Topic(
    "policy.observations",
    "policy/observations",
    Observation,
    STREAM,
    "the observation each action chunk was computed from (images, state vector, task), for recording",
    publishers=_who("policy"),
    subscribers=_who(),
)
EPISODE_EVENTS: Topic[EpisodeEvent] = Topic(
    "episode.events",
    "episode/events",
    EpisodeEvent,
    EVENT,
    "episode started / stopped, published by the recorder",
    publishers=_who("recorder", "evaluator"),
    subscribers=_who("robot", "policy", "console"),
)
CELL_CLOCK: Topic[ClockTick] = Topic(
    "cell.clock",
    "cell/clock",
    ClockTick,
    CONTROL_STREAM,
    "the cell's time when the twin's simulated clock is the cell's (published by the twin's robot service)",
    MAX_COMMAND_PAYLOAD_BYTES,
    publishers=_who("robot"),
    subscribers=_who(ANYONE),
)
DIAG_PING: Topic[Ping] = Topic(
    "diag.ping",
    "diag/ping",
    Ping,
    EVENT,
    "bus round-trip check: requests",
    publishers=_who("bus-check"),
    subscribers=_who("echo"),
)
DIAG_PONG: Topic[Ping] = Topic(
    "diag.pong",
    "diag/pong",
    Ping,
    EVENT,
    "bus round-trip check: echoes of diag/ping",
    publishers=_who("echo"),
    subscribers=_who("bus-check"),
)

#: the table: every topic of the cell by name
TOPICS: dict[str, Topic[Any]] = _table(
    CAMERA_DEVICE,
    CAMERA_FRAMES,
    ROBOT_STATE,
    ROBOT_TWIST,
    ROBOT_POSE,
    ROBOT_JOINT,
    ROBOT_GRIPPER,
    ROBOT_ESTOP,
    ROBOT_CHUNK_REQUEST,
    ROBOT_INFO,
    SIM_SCENE,
    SIM_TASK,
    POLICY_ACTIONS,
    POLICY_OBSERVATIONS,
    EPISODE_EVENTS,
    CELL_CLOCK,
    DIAG_PING,
    DIAG_PONG,
)


def topic(name: str) -> Topic[Any]:
    """The table row called ``name``. Raises ``KeyError`` listing the known names."""
    try:
        return TOPICS[name]
    except KeyError:
        raise KeyError(f"unknown topic {name!r} (known: {', '.join(TOPICS)})") from None
