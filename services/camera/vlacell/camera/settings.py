"""Settings of the camera service (environment prefix ``VLACELL_CAMERA_``; ``vlacell camera --help`` lists all).

The cameras come from exactly one of ``config_file`` (a YAML file, see :mod:`vlacell.camera.config`) and
``cameras`` (the same list as JSON: ``VLACELL_CAMERA_CAMERAS='[{"name": "top", "source": {...}}]'`` or
``--cameras '[...]'``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Self

from pydantic import Field, model_validator
from pydantic_settings import SettingsConfigDict

from vlacell.camera.config import CameraConfig, load_cameras, parse_cameras
from vlacell.camera.timing import FrameSetTiming
from vlacell.contracts.ports import HTTP_PORTS
from vlacell.core.settings import ServiceSettings


class CameraSettings(ServiceSettings):
    """Everything the camera service reads at start. Times in seconds, rates in hertz."""

    model_config = SettingsConfigDict(env_prefix="VLACELL_CAMERA_")

    http_port: int = HTTP_PORTS["camera"]
    config_file: Path | None = Field(default=None, description="YAML file with a top-level 'cameras:' list")
    cameras: list[dict[str, Any]] = Field(
        default_factory=list, description="the cameras as a JSON list (instead of config_file)"
    )
    output_rate_hz: float = Field(default=30.0, gt=0, le=240, description="frame sets published per second")
    frame_set_timing: FrameSetTiming = Field(
        default=FrameSetTiming.ARRIVAL,
        description="'arrival': a set as soon as every required camera has a new frame (at most 4/3 of "
        "output_rate_hz, at least every 1.5 periods); 'tick': on a fixed output_rate_hz schedule",
    )
    read_timeout_s: float = Field(
        default=1.0, gt=0, le=30, description="a source delivering nothing this long is reconnected"
    )
    reconnect_initial_s: float = Field(default=0.5, gt=0, description="first reconnect delay (then doubled)")
    reconnect_max_s: float = Field(default=10.0, gt=0, description="longest reconnect delay")
    stream_max_fps: float = Field(
        default=30.0, gt=0, le=240, description="upper bound of an MJPEG stream's frame rate per client"
    )

    @model_validator(mode="after")
    def _one_camera_source(self) -> Self:
        if (self.config_file is None) == (not self.cameras):
            raise ValueError(
                "give the cameras exactly one way: config_file (--config-file / VLACELL_CAMERA_CONFIG_FILE) "
                "or cameras (--cameras / VLACELL_CAMERA_CAMERAS as a JSON list)"
                + (", not both" if self.cameras else "")
            )
        if self.reconnect_max_s < self.reconnect_initial_s:
            raise ValueError(
                f"reconnect_max_s ({self.reconnect_max_s}) is below reconnect_initial_s "
                f"({self.reconnect_initial_s})"
            )
        return self

    def camera_configs(self) -> list[CameraConfig]:
        """The validated cameras from ``config_file`` or ``cameras``. Raises
        :class:`~vlacell.camera.config.CameraConfigError` naming every problem."""
        if self.config_file is not None:
            return load_cameras(self.config_file)
        return parse_cameras(self.cameras, origin="cameras setting")
