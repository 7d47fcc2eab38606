"""Camera configuration: one :class:`CameraConfig` per camera, loaded from a YAML file or a list of mappings.

A camera is a source (``source.type`` picks it from the registry in :mod:`vlacell.camera.sources.base`), a
pipeline (:class:`~vlacell.camera.pipeline.PipelineConfig`: colour, rotation, crop, resize), how its frames
travel (``encoding``: ``raw`` RGB or ``jpeg``), whether the frame set needs it (``required``) and how old its
frame may be before it is left out (``stale_after_ms``). File layout::

    cameras:
      - name: top
        source: {type: synthetic, width_px: 1280, height_px: 720, fps: 30}
        pipeline: {rotation: cw90, crop: {rows: [560, 1280], cols: [0, 720]}}
        encoding: jpeg
        jpeg_quality: 90

``pipeline.input_order`` defaults to the source's ``order`` (a mismatch given explicitly is an error: the
pipeline would refuse every frame). Errors are :class:`CameraConfigError` naming the file, the camera and the
field: a missing file, bad YAML, an unknown source type, duplicate names, and a pipeline that cannot work on
the size the source is configured to deliver. Where that size is only known once frames arrive (a video file,
a device's default mode, a Zenoh device stream) the capture worker checks it on the first frame and marks the
camera failed instead (:meth:`CameraConfig.build_pipeline`).
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any, Self

import yaml
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, model_validator

from vlacell.camera.pipeline import Pipeline, PipelineConfig
from vlacell.camera.sources.base import ChannelOrder, SourceConfig, parse_source_config

#: a camera name: one key-expression chunk (it appears in URLs and log fields)
NAME_PATTERN = r"^[A-Za-z0-9_\-]+$"


class CameraConfigError(ValueError):
    """The camera configuration is unusable; the message says where and why."""


class Encoding(StrEnum):
    """How a camera's frames travel in ``FrameSet``: ``raw`` RGB pixels (``rgb8``) or a ``jpeg`` bitstream."""

    RAW = "raw"
    JPEG = "jpeg"


def _source_order(source: SourceConfig) -> ChannelOrder | None:
    order = getattr(source, "order", None)
    return order if isinstance(order, ChannelOrder) else None


class CameraConfig(BaseModel):
    """One camera (see the module docstring). ``stale_after_ms``: a frame older than this is left out of the
    frame set (milliseconds, > 0); ``jpeg_quality``: 1..100, also used for HTTP snapshots of ``raw`` cameras."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field(min_length=1, max_length=64, pattern=NAME_PATTERN)
    source: Annotated[SourceConfig, BeforeValidator(parse_source_config)]
    pipeline: PipelineConfig = PipelineConfig()
    encoding: Encoding = Encoding.RAW
    jpeg_quality: int = Field(default=90, ge=1, le=100)
    required: bool = True
    stale_after_ms: float = Field(default=200.0, gt=0, le=60_000)

    @model_validator(mode="before")
    @classmethod
    def _inherit_input_order(cls, data: Any) -> Any:
        """``pipeline.input_order`` not given: take the source's ``order``."""
        if not isinstance(data, dict) or "source" not in data:
            return data
        pipeline = data.get("pipeline") or {}
        if not isinstance(pipeline, dict) or "input_order" in pipeline:
            return data
        try:
            source = parse_source_config(data["source"])
        except ValueError:  # pydantic's ValidationError included: the field validator reports it properly
            return data
        order = _source_order(source)
        if order is None:
            return data
        return {**data, "source": source, "pipeline": {**pipeline, "input_order": order}}

    @model_validator(mode="after")
    def _orders_agree(self) -> Self:
        order = _source_order(self.source)
        if order is not None and order != self.pipeline.input_order:
            raise ValueError(
                f"the {self.source.type} source delivers {order} but pipeline.input_order is "
                f"{self.pipeline.input_order}: drop pipeline.input_order or make them agree"
            )
        return self

    @property
    def stale_after_ns(self) -> int:
        """The staleness bound in nanoseconds."""
        return round(self.stale_after_ms * 1e6)

    def declared_size_px(self) -> tuple[int, int] | None:
        """(width, height) the source config asks for (``width_px`` / ``height_px``), if it names both."""
        width, height = getattr(self.source, "width_px", None), getattr(self.source, "height_px", None)
        if isinstance(width, int) and isinstance(height, int):
            return width, height
        return None

    def build_pipeline(self, input_size_px: tuple[int, int]) -> Pipeline:
        """The pipeline for frames of ``input_size_px`` (width, height). Raises :class:`CameraConfigError`
        naming the camera when the recipe cannot work on that size (e.g. a crop outside the image)."""
        try:
            return Pipeline(self.pipeline, input_size_px)
        except ValueError as exc:
            width, height = input_size_px
            raise CameraConfigError(
                f"camera {self.name!r}: pipeline impossible for the {width}x{height} px frames of its "
                f"{self.source.type} source: {exc}"
            ) from exc


def _describe(error: Any) -> str:
    where = ".".join(str(part) for part in error["loc"])
    return f"{where}: {error['msg']}" if where else str(error["msg"])


def parse_cameras(items: Sequence[Any], origin: str = "cameras") -> list[CameraConfig]:
    """Validate a list of camera mappings (from a file or ``VLACELL_CAMERA_CAMERAS``); ``origin`` prefixes
    every error. Checks each camera, unique names, and every pipeline against the source's declared size.

    Raises :class:`CameraConfigError` listing every problem found.
    """
    if not isinstance(items, Sequence) or isinstance(items, str | bytes) or not items:
        raise CameraConfigError(f"{origin}: expected a non-empty list of cameras")
    cameras: list[CameraConfig] = []
    problems: list[str] = []
    for index, item in enumerate(items):
        label = f"cameras[{index}]"
        if isinstance(item, dict) and isinstance(item.get("name"), str):
            label += f" ({item['name']})"
        if isinstance(item, CameraConfig):
            cameras.append(item)
            continue
        try:
            cameras.append(CameraConfig.model_validate(item))
        except ValidationError as exc:
            problems += [f"{label}: {_describe(error)}" for error in exc.errors()]
    names = [c.name for c in cameras]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        problems.append(f"duplicate camera names: {', '.join(duplicates)}")
    for camera in cameras:
        size = camera.declared_size_px()
        if size is not None:
            try:
                camera.build_pipeline(size)
            except CameraConfigError as exc:
                problems.append(str(exc))
    if problems:
        raise CameraConfigError(f"{origin}: invalid camera configuration:\n  " + "\n  ".join(problems))
    return cameras


def load_cameras(path: Path | str) -> list[CameraConfig]:
    """The cameras of a YAML file with a top-level ``cameras:`` list.

    Raises :class:`CameraConfigError` for a missing or unreadable file, invalid YAML, another layout, or any
    problem :func:`parse_cameras` finds.
    """
    path = Path(path)
    if not path.is_file():
        raise CameraConfigError(f"camera config file {str(path)!r} does not exist (or is not a file)")
    try:
        document = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise CameraConfigError(f"cannot read camera config file {str(path)!r}: {exc}") from exc
    except yaml.YAMLError as exc:
        raise CameraConfigError(f"{path}: not valid YAML: {exc}") from exc
    if not isinstance(document, dict) or "cameras" not in document:
        raise CameraConfigError(f"{path}: expected a mapping with a top-level 'cameras:' list")
    extra = sorted(set(document) - {"cameras"})
    if extra:
        raise CameraConfigError(f"{path}: unknown top-level keys {extra} (only 'cameras' is read)")
    return parse_cameras(document["cameras"], origin=str(path))
