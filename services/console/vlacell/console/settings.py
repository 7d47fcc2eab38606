"""Settings of the console service (environment prefix ``VLACELL_CONSOLE_``; ``vlacell console --help``)."""

from __future__ import annotations

from pydantic import Field, field_validator
from pydantic_settings import SettingsConfigDict

from vlacell.contracts.ports import HTTP_PORTS, local_url
from vlacell.core.settings import ServiceSettings


def _http_url(value: str) -> str:
    if not value.startswith(("http://", "https://")):
        raise ValueError(f"{value!r} is not an http:// or https:// URL")
    return value.rstrip("/")


class ConsoleSettings(ServiceSettings):
    """Everything the console reads at start: where the other services' control planes are, and the teleop
    timing (the page sends a frame every ``1 / teleop_rate_hz`` s; the console stops the arm when none came for
    ``deadman_ms``; every twist it publishes expires on the robot after ``twist_timeout_ms``)."""

    model_config = SettingsConfigDict(env_prefix="VLACELL_CONSOLE_")

    http_port: int = HTTP_PORTS["console"]
    robot_url: str = local_url("robot")
    camera_url: str = local_url("camera")
    policy_url: str = local_url("policy")
    recorder_url: str = local_url("recorder")
    teleop_rate_hz: float = Field(
        default=20.0, ge=5.0, le=100.0, description="frames per second the page sends"
    )
    deadman_ms: int = Field(
        default=100, ge=20, le=1000, description="no frame for this long while moving: a zero twist at once"
    )
    twist_timeout_ms: int = Field(
        default=100, ge=20, le=1000, description="each published twist expires on the robot after this long"
    )
    speed_fraction: float = Field(
        default=1.0, gt=0.0, le=1.0, description="full deflection = this fraction of one unit of action"
    )
    services_poll_s: float = Field(default=1.0, gt=0.0, le=60.0, description="how often /readyz is asked")
    http_timeout_s: float = Field(default=5.0, gt=0.0, le=120.0)

    @field_validator("robot_url", "camera_url", "policy_url", "recorder_url")
    @classmethod
    def _check_url(cls, value: str) -> str:
        return _http_url(value)

    def url(self, service: str) -> str:
        """The control plane of ``service`` (robot, camera, policy, recorder). Raises ``KeyError``."""
        return {"robot": self.robot_url, "camera": self.camera_url, "policy": self.policy_url,
                "recorder": self.recorder_url}[service]  # fmt: skip
