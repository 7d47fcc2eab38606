"""Twin-only messages: ground truth of the simulated scene and task success signals.

Published only by the MuJoCo twin on the ``sim/*`` topics; a real cell has no such topics. Policies must not
consume them (the scripted expert, which is privileged by design, is the exception).
"""

from __future__ import annotations

from typing import Self

from pydantic import BaseModel, Field, model_validator

from vlacell.contracts.messages.base import Message, MessageConfig, register
from vlacell.contracts.messages.robot import Quat, Vec3, check_quaternion


class ObjectPose(BaseModel):
    """Pose of one scene object in the base frame."""

    model_config = MessageConfig.config

    name: str = Field(min_length=1, max_length=64)
    kind: str = Field(
        description="cube, box or distractor (the distractor's shape is its kind: can, puck, bar)"
    )
    color: str
    shape: str = ""
    position_m: Vec3
    orientation_xyzw: Quat

    @model_validator(mode="after")
    def _check_quaternion(self) -> Self:
        check_quaternion(self.orientation_xyzw, "orientation_xyzw")
        return self


@register
class SceneState(Message):
    """Ground-truth poses of every object in the twin's scene (``header.stamp_ns`` = simulated time)."""

    SCHEMA = "vlacell.sim.SceneState"
    VERSION = 1

    objects: tuple[ObjectPose, ...]
    scenario_seed: int | None = None


@register
class TaskStatus(Message):
    """Success signals of the pick-and-place task for each cube in the scene."""

    SCHEMA = "vlacell.sim.TaskStatus"
    VERSION = 1

    grasped: dict[str, bool] = Field(
        description="cube colour -> held between both finger pads, off the table"
    )
    in_box: dict[str, bool] = Field(description="cube colour -> resting inside the box")
