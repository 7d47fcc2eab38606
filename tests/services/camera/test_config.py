"""Camera configuration and settings: the examples load, and every kind of mistake gets a clear error."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from tests.conftest import REPO
from tests.harness.paths import CAMERA_EXAMPLES
from vlacell.camera.config import CameraConfig, CameraConfigError, Encoding, load_cameras, parse_cameras
from vlacell.camera.settings import CameraSettings
from vlacell.camera.sources.base import ChannelOrder
from vlacell.camera.sources.zenoh import ZenohSourceConfig

EXAMPLES = CAMERA_EXAMPLES


def write(tmp_path: Path, cameras: Any, name: str = "cameras.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump({"cameras": cameras}))
    return path


def synthetic(name: str = "top", **extra: Any) -> dict[str, Any]:
    return {"name": name, "source": {"type": "synthetic", "width_px": 640, "height_px": 480}, **extra}


def test_examples_load() -> None:
    synth = load_cameras(EXAMPLES / "synthetic.yaml")
    assert [c.name for c in synth] == ["top", "side", "wrist"]
    sizes = {c.declared_size_px() for c in synth}
    rates = {getattr(c.source, "fps", None) for c in synth}
    assert len(sizes) == 3 and len(rates) == 3, "three resolutions at three rates"
    top = synth[0]
    assert top.encoding is Encoding.JPEG and top.jpeg_quality == 90
    assert top.build_pipeline((1280, 720)).output_size_px == (256, 256)
    assert synth[2].required is False

    twin = load_cameras(EXAMPLES / "twin.yaml")
    assert [c.name for c in twin] == ["top", "side", "wrist"]
    for camera in twin:
        assert isinstance(camera.source, ZenohSourceConfig) and camera.source.camera == camera.name
        assert camera.source.order is ChannelOrder.RGB and camera.pipeline.rotation.value == "none"
        assert camera.declared_size_px() is None  # known from the first frame

    (reference,) = load_cameras(EXAMPLES / "reference_top.yaml")
    assert reference.build_pipeline((1280, 720)).output_size_px == (720, 720)


def test_input_order_defaults_to_the_source_order() -> None:
    (rgb,) = parse_cameras([synthetic()])
    assert rgb.pipeline.input_order is ChannelOrder.RGB
    bgr_source = {"name": "usb", "source": {"type": "opencv", "device": 0}, "pipeline": {"rotation": "cw90"}}
    (bgr,) = parse_cameras([bgr_source])
    assert bgr.pipeline.input_order is ChannelOrder.BGR and bgr.pipeline.rotation.value == "cw90"


@pytest.mark.parametrize(
    ("cameras", "expected"),
    [
        ([{"name": "top", "source": {"type": "kinect"}}], "unknown camera source 'kinect' (known: "),
        ([synthetic(), synthetic()], "duplicate camera names: top"),
        ([synthetic(pipeline={"crop": {"rows": [0, 720], "cols": [0, 720]}})],
         "camera 'top': pipeline impossible for the 640x480 px frames of its synthetic source: crop rows 0:720"),
        ([synthetic(pipeline={"rotation": "cw90", "crop": {"rows": [0, 480], "cols": [0, 600]}})],
         "crop cols 0:600 outside the rotated image of 480 cols"),
        ([synthetic(pipeline={"input_order": "bgr"})],
         "the synthetic source delivers rgb but pipeline.input_order is bgr"),
        ([synthetic(name="top camera")], "cameras[0] (top camera): name: String should match pattern"),
        ([synthetic(jpeg_quality=101)], "jpeg_quality: Input should be less than or equal to 100"),
        ([synthetic(stale_after_ms=0)], "stale_after_ms: Input should be greater than 0"),
        ([synthetic(encoding="png")], "encoding: Input should be 'raw' or 'jpeg'"),
        ([synthetic(colour="red")], "colour: Extra inputs are not permitted"),
        ([{"name": "top"}], "source: Field required"),
        ([], "expected a non-empty list of cameras"),
    ],
    ids=["unknown-source", "duplicates", "crop-outside", "crop-outside-rotated", "order-mismatch", "bad-name",
         "quality", "stale-bound", "encoding", "extra-field", "no-source", "empty"],
)  # fmt: skip
def test_config_errors_are_clear(tmp_path: Path, cameras: Any, expected: str) -> None:
    path = write(tmp_path, cameras)
    with pytest.raises(CameraConfigError) as info:
        load_cameras(path)
    message = str(info.value)
    assert expected in message, message
    assert str(path) in message


def test_file_level_errors(tmp_path: Path) -> None:
    with pytest.raises(CameraConfigError, match="does not exist"):
        load_cameras(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("cameras: [\n")
    with pytest.raises(CameraConfigError, match="not valid YAML"):
        load_cameras(bad)
    bad.write_text("- name: top\n")
    with pytest.raises(CameraConfigError, match="top-level 'cameras:' list"):
        load_cameras(bad)
    bad.write_text(yaml.safe_dump({"cameras": [synthetic()], "camras": []}))
    with pytest.raises(CameraConfigError, match=r"unknown top-level keys \['camras'\]"):
        load_cameras(bad)


def test_every_problem_is_reported_at_once(tmp_path: Path) -> None:
    cameras = [synthetic("a", jpeg_quality=0), {"name": "b", "source": {"type": "nope"}}]
    with pytest.raises(CameraConfigError) as info:
        load_cameras(write(tmp_path, cameras))
    assert "cameras[0] (a): jpeg_quality" in str(info.value) and "cameras[1] (b): source" in str(info.value)


def test_camera_config_helpers() -> None:
    camera = CameraConfig.model_validate(synthetic(stale_after_ms=150))
    assert camera.stale_after_ns == 150_000_000
    assert camera.declared_size_px() == (640, 480)
    with pytest.raises(CameraConfigError, match="camera 'top': pipeline impossible for the 10x10 px"):
        CameraConfig.model_validate(
            synthetic(pipeline={"crop": {"rows": [0, 20], "cols": [0, 5]}})
        ).build_pipeline((10, 10))


# -- settings ---------------------------------------------------------------------------------------------


def test_settings_need_exactly_one_camera_source(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("VLACELL_CAMERA_CAMERAS", raising=False)
    monkeypatch.delenv("VLACELL_CAMERA_CONFIG_FILE", raising=False)
    with pytest.raises(ValueError, match="exactly one way"):
        CameraSettings()
    with pytest.raises(ValueError, match="not both"):
        CameraSettings(config_file=EXAMPLES / "synthetic.yaml", cameras=[synthetic()])
    with pytest.raises(ValueError, match="reconnect_max_s"):
        CameraSettings(cameras=[synthetic()], reconnect_initial_s=5, reconnect_max_s=1)
    settings = CameraSettings(config_file=EXAMPLES / "synthetic.yaml")
    assert settings.http_port == 8001 and settings.output_rate_hz == 30
    assert settings.reconnect_initial_s == 0.5 and settings.reconnect_max_s == 10
    assert [c.name for c in settings.camera_configs()] == ["top", "side", "wrist"]


def test_settings_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("VLACELL_CAMERA_CAMERAS", json.dumps([synthetic("env_cam")]))
    monkeypatch.setenv("VLACELL_CAMERA_OUTPUT_RATE_HZ", "15")
    settings = CameraSettings()
    assert settings.output_rate_hz == 15
    assert [c.name for c in settings.camera_configs()] == ["env_cam"]
    monkeypatch.setenv("VLACELL_CAMERA_CAMERAS", json.dumps([synthetic("x", source={"type": "nope"})]))
    with pytest.raises(CameraConfigError, match="cameras setting: invalid camera configuration"):
        CameraSettings().camera_configs()


def run_cli(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "vlacell.tools.cli", "camera", *argv],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )


@pytest.mark.integration
def test_command_line_errors_exit_2_with_the_reason(tmp_path: Path) -> None:
    crop = synthetic(pipeline={"crop": {"rows": [0, 900], "cols": [0, 100]}})
    out = run_cli("--config-file", str(write(tmp_path, [crop])))
    assert out.returncode == 2
    assert "vlacell camera:" in out.stderr and "crop rows 0:900 outside" in out.stderr
    out = run_cli("--cameras", json.dumps([{"name": "a", "source": {"type": "gopro"}}]))
    assert out.returncode == 2 and "unknown camera source 'gopro'" in out.stderr
    out = run_cli()
    assert out.returncode == 2 and "exactly one way" in out.stderr
    out = run_cli("--help")
    assert out.returncode == 0
    for option in ("--config-file", "--cameras", "--output-rate-hz", "VLACELL_CAMERA_READ_TIMEOUT_S"):
        assert option in out.stdout
