"""The feature mapping between the cell and a LeRobot checkpoint (no torch needed)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import yaml
from pydantic import ValidationError

from tests.harness.paths import POLICY_EXAMPLES
from vlacell.contracts.messages import ControlMode, Header, RobotState
from vlacell.contracts.reference import REFERENCE_ACTION_NAMES, REFERENCE_STATE_NAMES
from vlacell.policy.features import STATE_SOURCES, FeatureMapping, FeatureMismatchError
from vlacell.policy.runners.base import RUNNERS, RunnerError

EXAMPLE = POLICY_EXAMPLES / "reference_smolvla.yaml"
CAMS = ("observation.images.camera1", "observation.images.camera2", "observation.images.camera3")


def checkpoint_features(state: int = 7, action: int = 7, images: tuple[str, ...] = CAMS) -> tuple[Any, Any]:
    """Features in the JSON form of a checkpoint's ``config.json``."""
    inputs: dict[str, Any] = {key: {"type": "VISUAL", "shape": [3, 720, 720]} for key in images}
    inputs["observation.state"] = {"type": "STATE", "shape": [state]}
    return inputs, {"action": {"type": "ACTION", "shape": [action]}}


def test_reference_mapping_fits_the_reference_features() -> None:
    mapping = FeatureMapping.reference()
    assert mapping.image_keys == CAMS
    assert mapping.state == REFERENCE_STATE_NAMES and mapping.actions == REFERENCE_ACTION_NAMES
    mapping.validate_against(*checkpoint_features())


def test_every_mismatch_is_named() -> None:
    mapping = FeatureMapping(
        cameras={"top": "observation.images.top", "side": CAMS[1]},
        state=(*REFERENCE_STATE_NAMES, *STATE_SOURCES[7:]),
    )
    inputs, outputs = checkpoint_features(action=6)
    inputs["observation.environment_state"] = {"type": "ENV", "shape": [4]}
    outputs["action.extra"] = {"type": "ACTION", "shape": [1]}
    with pytest.raises(FeatureMismatchError) as info:
        mapping.validate_against(inputs, outputs)
    message = str(info.value)
    assert isinstance(info.value, RunnerError)
    assert len(info.value.problems) == 7, message
    for needle in (
        "camera 'top' -> 'observation.images.top'",
        "'observation.images.camera1' of the checkpoint has no camera",
        "'observation.images.camera3' of the checkpoint has no camera",
        "state feature 'observation.state': the mapping has 14 values, the checkpoint has shape [7]",
        "'observation.environment_state'",
        "action feature 'action': the mapping has 7 values, the checkpoint has shape [6]",
        "'action.extra'",
    ):
        assert needle in message


def test_missing_state_feature_and_wrong_type() -> None:
    inputs, outputs = checkpoint_features()
    inputs["observation.state"]["type"] = "ENV"
    with pytest.raises(FeatureMismatchError, match="has type ENV, expected STATE"):
        FeatureMapping.reference().validate_against(inputs, outputs)
    del inputs["observation.state"]
    with pytest.raises(FeatureMismatchError, match=r"state feature 'observation\.state' is missing"):
        FeatureMapping.reference().validate_against(inputs, outputs)


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"cameras": {"a": CAMS[0], "b": CAMS[0]}}, "fed by several cameras"),
        ({"cameras": {"a": CAMS[0]}, "state": ("pose.x", "pose.w")}, "unknown state sources ['pose.w']"),
        ({"cameras": {"a": CAMS[0]}, "actions": ("x", "x")}, "actions names repeated"),
        ({"cameras": {}}, "at least 1"),
    ],
    ids=["shared-key", "unknown-source", "repeated-action", "no-camera"],
)
def test_mapping_rejects_bad_configs(kwargs: dict[str, Any], needle: str) -> None:
    with pytest.raises(ValidationError, match=needle.replace("[", r"\[").replace("]", r"\]")):
        FeatureMapping(**kwargs)


def test_compose_state_from_the_robot_state() -> None:
    state = RobotState(
        header=Header(stamp_ns=1, seq=0, source="test"),
        joint_positions_rad=(0.1, -1.5, 1.5, -1.6, -1.57, 0.2),
        joint_velocities_radps=(0.0,) * 6,
        tcp_position_m=(0.5, 0.1, 0.3),
        tcp_orientation_xyzw=(0.0, 1.0, 0.0, 0.0),
        tcp_linear_mps=(0.0, 0.0, 0.0),
        tcp_angular_radps=(0.0, 0.0, 0.0),
        gripper_position_m=0.02,
        mode=ControlMode.IDLE,
        applied_linear_mps=(0.0, 0.0, 0.0),
        applied_angular_radps=(0.0, 0.0, 0.0),
    )
    reference = FeatureMapping.reference().compose_state(state)
    assert reference.dtype == np.float32
    np.testing.assert_allclose(reference, [0.5, 0.1, 0.3, 0.0, 1.0, 0.0, 0.0], rtol=1e-6)
    full = FeatureMapping(cameras={"top": CAMS[0]}, state=STATE_SOURCES).compose_state(state)
    np.testing.assert_allclose(full[7:], [0.1, -1.5, 1.5, -1.6, -1.57, 0.2, 0.02], rtol=1e-6)


def test_the_shipped_example_is_the_reference_mapping() -> None:
    document = yaml.safe_load(EXAMPLE.read_text())
    config = RUNNERS.parse(document)
    assert type(config).__name__ == "LeRobotConfig"
    assert config.mapping == FeatureMapping.reference()  # type: ignore[attr-defined]
    assert config.vlm_dtype == "bfloat16"  # type: ignore[attr-defined]
