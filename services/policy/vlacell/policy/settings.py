"""Settings of the policy service (environment prefix ``VLACELL_POLICY_``; ``vlacell policy --help`` lists all).

The runner is chosen by ``runner.type`` (``scripted`` default, ``lerobot`` for a checkpoint); its own fields sit
beside it: ``VLACELL_POLICY_RUNNER__TYPE=lerobot VLACELL_POLICY_RUNNER__POLICY_PATH=/models/smolvla``.
``--policy-path DIR`` is the short form of a ``lerobot`` runner on ``DIR``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

from pydantic import BeforeValidator, Field, model_validator
from pydantic_settings import SettingsConfigDict

from vlacell.contracts.ports import HTTP_PORTS
from vlacell.core.settings import ServiceSettings
from vlacell.policy.features import FeatureMapping
from vlacell.policy.runners.base import RUNNERS, RunnerConfig


def _parse_runner(value: Any) -> RunnerConfig:
    return RUNNERS.parse(value)


class PolicySettings(ServiceSettings):
    """Everything the policy service reads at start."""

    model_config = SettingsConfigDict(env_prefix="VLACELL_POLICY_")

    http_port: int = HTTP_PORTS["policy"]
    runner: Annotated[RunnerConfig, BeforeValidator(_parse_runner)] = Field(
        default_factory=lambda: RUNNERS.parse({"type": "scripted"})
    )
    policy_path: Path | None = Field(
        default=None, description="shorthand: a lerobot runner on this directory"
    )
    mapping: FeatureMapping = Field(
        default_factory=FeatureMapping.reference,
        description="cameras -> policy image keys, state composition, action names (lerobot runners)",
    )
    max_observation_age_ms: float = Field(
        default=200.0, gt=0.0, description="an older frame set (on the robot state's clock) is rejected"
    )
    default_task: str = Field(default="", max_length=1000, description="prompt when no episode runs")
    run_without_episode: bool = Field(default=False, description="infer with default_task outside episodes")
    added_latency_ms: float = Field(
        default=0.0,
        ge=0.0,
        le=60_000.0,
        description="wait this long after every inference before publishing: rehearses a slower model's "
        "timing (e.g. a full-size VLA) on the twin with a fast runner",
    )
    reject_retry_ms: int = Field(
        default=20,
        gt=0,
        le=10_000,
        description="after a rejected observation, try the next one this much later",
    )
    liveness_period_ms: int = Field(
        default=50, gt=0, le=10_000, description="how often the episode owner's presence is checked"
    )
    retry_interval_ms: int = Field(
        default=250, gt=0, description="while enabled and no chunk was sent yet, try this often"
    )

    @model_validator(mode="after")
    def _effective_runner(self) -> PolicySettings:
        """``policy_path`` selects a lerobot runner; a lerobot runner without its own mapping gets ``mapping``."""
        runner = self.runner
        if self.policy_path is not None:
            runner = RUNNERS.parse(
                {"type": "lerobot", "policy_path": self.policy_path, "mapping": self.mapping}
            )
        elif runner.type == "lerobot" and "mapping" not in runner.model_fields_set:
            runner = runner.model_copy(update={"mapping": self.mapping})
        object.__setattr__(self, "runner", runner)
        return self

    @property
    def uses_scene(self) -> bool:
        """Whether the runner needs the twin's ground truth (the scripted expert)."""
        return self.runner.type == "scripted"

    def runner_mapping(self) -> FeatureMapping:
        """The mapping the service composes observations with (the lerobot runner's own, else ``mapping``)."""
        mapping = getattr(self.runner, "mapping", None)
        return mapping if isinstance(mapping, FeatureMapping) else self.mapping
