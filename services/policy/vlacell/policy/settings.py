"""Settings of the policy service (environment prefix ``VLACELL_POLICY_``; ``vlacell policy --help`` lists all).

The runner is chosen by ``runner.type`` (``scripted`` default, ``lerobot`` for a checkpoint); its own fields sit
beside it: ``VLACELL_POLICY_RUNNER__TYPE=lerobot VLACELL_POLICY_RUNNER__POLICY_PATH=/models/smolvla``.
``--policy-path DIR`` is the short form of a ``lerobot`` runner on ``DIR``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

from pydantic import BeforeValidator, Field, ValidationError, model_validator
from pydantic_settings import SettingsConfigDict

from vlacell.contracts.ports import HTTP_PORTS
from vlacell.contracts.reference import ActionMapping
from vlacell.core.settings import ServiceSettings
from vlacell.policy.features import FeatureMapping
from vlacell.policy.runners.base import RUNNERS, RunnerConfig


def _parse_runner(value: Any) -> RunnerConfig:
    return RUNNERS.parse(value)


def read_config_file(path: Path) -> Any:
    """A YAML (or JSON) file's content. Raises ``ValueError`` naming the file."""
    import yaml

    try:
        return yaml.safe_load(path.expanduser().read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f"cannot read {path}: {exc}") from exc


def _from_file[T](parse: Callable[[Any], T], path: Path) -> T:
    """``parse`` of a config file's content. Raises ``ValueError`` naming the file and every problem."""
    try:
        return parse(read_config_file(path))
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e['loc']) or '(top)'}: {e['msg']}" for e in exc.errors()
        )
        raise ValueError(f"{path}: {problems}") from None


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
    runner_file: Path | None = Field(
        default=None,
        description="a YAML/JSON file holding the runner (e.g. examples/reference_smolvla.yaml); replaces runner",
    )
    mapping_file: Path | None = Field(
        default=None,
        description="a YAML/JSON file holding the feature mapping (or a runner file: its mapping:); replaces mapping",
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
    fresh_frame_wait_ms: float = Field(
        default=50.0,
        ge=0.0,
        le=1000.0,
        description="on a chunk request, wait at most this long (host time) for the next frame set when the newest "
        "arrived more than fresh_frame_age_ms ago: a chunk computed from an older capture reaches the robot after "
        "its first step's time and loses it; 0: serve the newest at once. Never while the twin holds the time",
    )
    exact_frame_wait_s: float = Field(
        default=10.0,
        gt=0.0,
        le=600.0,
        description="exact lockstep (a request with observe_at_stamp): wait at most this long (host time) for "
        "the frame set captured at the request's instant and the robot state of it, then reject and retry",
    )
    fresh_frame_age_ms: float = Field(
        default=4.0,
        ge=0.0,
        le=1000.0,
        description="a frame set that arrived this recently (host time) is served",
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
    robot_action_mapping: ActionMapping | None = Field(
        default=None,
        description="the action mapping the robot applies (vlacell up / eval pass it): a runner whose actions "
        "mean otherwise refuses to start; the robot's own robot.info is checked as it arrives either way",
    )
    allow_action_mapping_mismatch: bool = Field(
        default=False,
        description="serve even when the robot's action mapping differs from the one the policy was trained "
        "with (logged as an error): only for deliberately rescaled runs",
    )

    @model_validator(mode="after")
    def _effective_runner(self) -> PolicySettings:
        """``runner_file`` / ``mapping_file`` are read; ``policy_path`` selects a lerobot runner (on the file's
        runner, if one is given, with its path replaced); a lerobot runner without its own mapping gets
        ``mapping``. Raises ``ValueError`` naming a file that cannot be read or does not validate."""
        if self.mapping_file is not None:
            mapping = _from_file(
                lambda d: FeatureMapping.model_validate(d.get("mapping", d) if isinstance(d, dict) else d),
                self.mapping_file,
            )
            object.__setattr__(self, "mapping", mapping)
        if self.runner_file is not None:
            object.__setattr__(self, "runner", _from_file(RUNNERS.parse, self.runner_file))
        runner = self.runner
        if self.policy_path is not None and self.runner_file is not None and runner.type == "lerobot":
            update: dict[str, Any] = {"policy_path": self.policy_path}
            if self.mapping_file is not None:
                update["mapping"] = self.mapping
            runner = runner.model_copy(update=update)
        elif self.policy_path is not None:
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
