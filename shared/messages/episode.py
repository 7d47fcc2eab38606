"""Episode lifecycle events, published by the recorder and followed by the policy and robot services."""

from __future__ import annotations

from enum import StrEnum

from pydantic import Field

from shared.messages.base import Message, register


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

    ``scenario_json``: on start, what the twin resets its scene to, as the JSON body of the robot's
    ``POST /reset`` (``{"scenario": {...}}`` or ``{"random": {"seed": 3}}``); empty = leave the scene as it is.
    The robot holds on every start and stop (queued policy steps are dropped).
    """

    SCHEMA = "vlacell.episode.EpisodeEvent"
    VERSION = 2

    episode_id: str = Field(min_length=1, max_length=64)
    kind: EpisodeEventKind
    task: str = Field(default="", max_length=1000)
    outcome: Outcome | None = None
    scenario_json: str = Field(default="", max_length=200_000)
