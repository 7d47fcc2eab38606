"""Policy messages: action chunks."""

from __future__ import annotations

from typing import Annotated, Self

import numpy as np
from pydantic import BaseModel, Field, model_validator

from vlacell.contracts.limits import MAX_CHUNK_HORIZON_NS, MAX_CHUNK_STEPS, MAX_STAMP_NS, MAX_VECTOR_DIMS
from vlacell.contracts.messages.base import Message, MessageConfig, array, register
from vlacell.contracts.messages.camera import FrameSet


class ChunkTiming(BaseModel):
    """Where a chunk's time went inside the policy service: ns on its clock (the cell's), in chain order.

    - ``frameset_stamp_ns``: the frame set's ``header.stamp_ns`` (when the camera service published it);
    - ``request_ns``: when the robot's chunk request behind this inference arrived (None: no request, a retry);
    - ``observation_ns``: when the observation was taken from the newest frame set and robot state (after any
      wait for a fresh frame set);
    - ``inference_start_ns`` / ``inference_end_ns``: the model's call (end includes a configured added latency).

    The chunk's own ``header.stamp_ns`` is its publish time. Order: observation <= start <= end."""

    model_config = MessageConfig.config

    frameset_stamp_ns: int = Field(ge=0, le=MAX_STAMP_NS)
    request_ns: int | None = Field(default=None, ge=0, le=MAX_STAMP_NS)
    observation_ns: int = Field(ge=0, le=MAX_STAMP_NS)
    inference_start_ns: int = Field(ge=0, le=MAX_STAMP_NS)
    inference_end_ns: int = Field(ge=0, le=MAX_STAMP_NS)

    @model_validator(mode="after")
    def _check_order(self) -> Self:
        if not self.observation_ns <= self.inference_start_ns <= self.inference_end_ns:
            raise ValueError("timing must run observation <= inference start <= inference end")
        return self


@register
class ActionChunk(Message):
    """A sequence of actions computed from one observation.

    - ``observation_stamp_ns``: the stamp of the observation the chunk was computed from (the capture time of
      its oldest camera frame, on the devices' clock: the robot schedules the steps on that clock).
    - ``target_stamps_ns``: int64 ``(T,)``, when each step should be applied (ns since the epoch): strictly
      increasing, none before the observation, the last at most ``MAX_CHUNK_HORIZON_NS`` (60 s) after it.
    - ``actions``: float32 ``(T, D)``, in the units named by ``action_names`` (``D`` entries); at most
      ``MAX_CHUNK_STEPS`` (1000) steps.
    - ``timing``: the policy service's stamps for the latency chain (:class:`ChunkTiming`); None from a
      producer that keeps none. Version 2 added it; v1 payloads read as v2 without it.
    """

    SCHEMA = "vlacell.policy.ActionChunk"
    VERSION = 2
    READS_VERSIONS = frozenset({1})

    observation_stamp_ns: int = Field(ge=0, le=MAX_STAMP_NS)
    action_names: tuple[Annotated[str, Field(max_length=64)], ...] = Field(
        min_length=1, max_length=MAX_VECTOR_DIMS
    )
    target_stamps_ns: array(dtype="int64", shape=(None,))  # type: ignore[valid-type]
    actions: array(dtype="float32", shape=(None, None))  # type: ignore[valid-type]
    timing: ChunkTiming | None = None

    @model_validator(mode="after")
    def _check_shapes(self) -> Self:
        steps, dims = self.actions.shape
        if steps > MAX_CHUNK_STEPS:
            raise ValueError(f"a chunk holds at most {MAX_CHUNK_STEPS} steps, got {steps}")
        if steps == 0 or self.target_stamps_ns.shape != (steps,):
            raise ValueError(
                f"{steps} action steps need as many target stamps, got {self.target_stamps_ns.shape}"
            )
        if dims != len(self.action_names):
            raise ValueError(f"actions have {dims} dimensions but {len(self.action_names)} names")
        first, last = int(self.target_stamps_ns[0]), int(self.target_stamps_ns[-1])
        if first < self.observation_stamp_ns:
            raise ValueError("target_stamps_ns must not lie before the observation")
        if last - self.observation_stamp_ns > MAX_CHUNK_HORIZON_NS:
            raise ValueError(
                f"the chunk's last step lies {(last - self.observation_stamp_ns) / 1e9:.1f} s after the observation "
                f"(at most {MAX_CHUNK_HORIZON_NS / 1e9:.0f} s)"
            )
        if not bool((self.target_stamps_ns[1:] > self.target_stamps_ns[:-1]).all()):
            raise ValueError("target_stamps_ns must be strictly increasing")
        if not bool(np.isfinite(self.actions).all()):
            raise ValueError("actions must be finite")
        return self


@register
class Observation(Message):
    """One observation exactly as a policy consumes it: the camera images, the state vector, the task.

    ``header.stamp_ns`` is the capture time of the oldest of its frames (the chunk's ``observation_stamp_ns``).
    ``state`` is float32 ``(S,)``
    with one name per entry in ``state_names`` (the reference model: TCP xyz + quaternion xyzw).
    """

    SCHEMA = "vlacell.policy.Observation"
    VERSION = 1

    frames: FrameSet
    state_names: tuple[Annotated[str, Field(max_length=64)], ...] = Field(max_length=MAX_VECTOR_DIMS)
    state: array(dtype="float32", shape=(None,))  # type: ignore[valid-type]
    task: str = Field(default="", max_length=1000)

    @model_validator(mode="after")
    def _check_state(self) -> Self:
        if self.state.shape != (len(self.state_names),):
            raise ValueError(f"state has shape {self.state.shape} but {len(self.state_names)} names")
        if not bool(np.isfinite(self.state).all()):
            raise ValueError("state must be finite")
        return self
