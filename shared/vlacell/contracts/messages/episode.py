"""Episode lifecycle events, published by the recorder and followed by the policy and robot services."""

from __future__ import annotations

from enum import StrEnum

from pydantic import Field

from vlacell.contracts.messages.base import Message, register
from vlacell.contracts.scenario import ScenarioRequest


class EpisodeEventKind(StrEnum):
    """What happened to the episode."""

    STARTED = "started"
    STOPPED = "stopped"


class Outcome(StrEnum):
    """How an episode ended."""

    SUCCESS = "success"
    FAILURE = "failure"
    ABORTED = "aborted"
    CRASHED = "crashed"


@register
class EpisodeEvent(Message):
    """An episode started (with its task prompt) or stopped (with its outcome).

    ``scenario``: on start, what the twin resets its scene to (the body of the robot's ``POST /reset``);
    ``None`` = leave the scene as it is.
    The robot holds on every start and stop (queued policy steps are dropped).
    """

    SCHEMA = "vlacell.episode.EpisodeEvent"
    VERSION = 3

    episode_id: str = Field(min_length=1, max_length=64)
    kind: EpisodeEventKind
    task: str = Field(default="", max_length=1000)
    outcome: Outcome | None = None
    scenario: ScenarioRequest | None = None
