"""Settings of the robot service (environment prefix ``VLACELL_ROBOT_``; ``vlacell robot --help`` lists all).

The backend is chosen by ``backend.type`` (``mujoco`` default, ``ur_rtde`` for a real UR); its own fields sit
beside it: ``VLACELL_ROBOT_BACKEND__TYPE=ur_rtde VLACELL_ROBOT_BACKEND__HOST=192.168.1.10``.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BeforeValidator, Field, field_validator
from pydantic_settings import SettingsConfigDict

from vlacell.contracts.messages import ControlAuthority
from vlacell.contracts.ports import HTTP_PORTS
from vlacell.contracts.reference import REFERENCE_ACTION_NAMES, ActionMapping
from vlacell.core.settings import ServiceSettings
from vlacell.robot.backends.base import BackendConfig, parse_backend_config
from vlacell.robot.executor import MergeStrategy
from vlacell.robot.safety import SafetyLimits


class RobotSettings(ServiceSettings):
    """Everything the robot service reads at start."""

    model_config = SettingsConfigDict(env_prefix="VLACELL_ROBOT_")

    http_port: int = HTTP_PORTS["robot"]
    backend: Annotated[BackendConfig, BeforeValidator(parse_backend_config)] = Field(
        default_factory=lambda: parse_backend_config({"type": "mujoco"})
    )
    limits: SafetyLimits = SafetyLimits()
    action_names: tuple[str, ...] = REFERENCE_ACTION_NAMES
    action_mapping: ActionMapping = ActionMapping()
    merge_strategy: MergeStrategy = Field(
        default=MergeStrategy.WEIGHTED_AVERAGE, description="how overlapping chunk steps are combined"
    )
    ensemble_coefficient: float = Field(
        default=0.01,
        ge=0.0,
        le=10.0,
        description="temporal_ensemble: the weight of a step's i-th prediction is exp(-m i), oldest i = 0",
    )
    chunk_request_threshold: float = Field(default=0.5, ge=0.0, le=1.0)
    chunk_request_interval_ms: int = Field(default=250, gt=0, description="re-ask at most this often")
    realtime: bool = Field(default=True, description="pace the twin's simulated clock to wall time")
    authority: ControlAuthority = Field(
        default=ControlAuthority.POLICY,
        description="who may move the arm at start: policy (chunks) or teleop (twist/pose/joint/gripper); "
        "switched with POST /authority",
    )
    accept_chunks_outside_episodes: bool = Field(
        default=False,
        description="run policy chunks with no episode running (a policy with run_without_episode)",
    )
    max_queue_horizon_s: float = Field(
        default=5.0, gt=0.0, le=60.0, description="chunk steps further ahead than this are dropped (s)"
    )
    liveness_period_ms: int = Field(
        default=50,
        gt=0,
        le=10_000,
        description="how often the episode owner's and policy's presence is checked",
    )
    lockstep: bool = Field(
        default=False,
        description="twin: inside episodes run as fast as the cores allow and hold the simulated time while a "
        "requested chunk is late (evaluation, data collection); paced to wall time between episodes",
    )
    lockstep_exact: bool = Field(
        default=False,
        description="lockstep: hold the simulated time at every chunk request until its answer is queued, and "
        "queue it as if it came lockstep_budget_ms later: one scene and policy give one trajectory, whatever the "
        "host's speed (off: the policy computes while the twin runs on, holding only when the queue runs dry)",
    )
    lockstep_budget_ms: float = Field(
        default=0.0,
        ge=0.0,
        le=60_000,
        description="lockstep: simulated time a request may take (exact: the latency every chunk is given; "
        "off: the time the twin runs on before it holds)",
    )
    lockstep_timeout_s: float = Field(
        default=30.0, gt=0.0, le=3600, description="lockstep: host seconds to hold before going on regardless"
    )
    camera_rate_hz: float = Field(default=30.0, gt=0.0, le=120.0, description="twin camera device streams")
    camera_rates_hz: dict[str, float] = Field(
        default_factory=dict, description='per-camera override of camera_rate_hz, e.g. {"wrist": 15}'
    )
    publish_cameras: bool = True
    scene_rate_hz: float = Field(default=10.0, gt=0.0, description="twin ground truth and task signals")
    tick_stale_periods: int = Field(
        default=25, gt=0, description="/readyz fails after this many missed ticks"
    )

    @field_validator("camera_rates_hz")
    @classmethod
    def _check_rates(cls, value: dict[str, float]) -> dict[str, float]:
        bad = {name: rate for name, rate in value.items() if not 0.0 < rate <= 120.0}
        if bad:
            raise ValueError(f"camera rates must be in (0, 120] Hz, got {bad}")
        return value
