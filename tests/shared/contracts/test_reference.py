"""The reference model's action and state layout."""

from __future__ import annotations

import numpy as np
import pytest

from vlacell.contracts.reference import REFERENCE_ACTION_NAMES, ActionMapping, map_action

M = ActionMapping()


@pytest.mark.parametrize(
    ("action", "linear", "angular", "gripper", "reasons"),
    [
        ([1, 0, -1, 0, 0, 1, 0.0], [0.05, 0, -0.05], [0, 0, 0.25], 0.025, 0),
        ([0.5, 0, 0, 0, 0.5, 0, 0.51], [0.025, 0, 0], [0, 0.125, 0], 0.0, 0),
        ([0, 0, 0, 0, 0, 0, 0.5], [0, 0, 0], [0, 0, 0], 0.025, 0),  # threshold: strictly above closes
        ([3, 0, 0, 0, 0, -2, 1.0], [0.05, 0, 0], [0, 0, -0.25], 0.0, 1),  # clipped, with a reason
    ],
    ids=["full-scale", "half-scale-close", "at-threshold-open", "out-of-range"],
)
def test_map_action(action: list[float], linear: list[float], angular: list[float], gripper: float,
                    reasons: int) -> None:  # fmt: skip
    mapped = map_action(np.array(action), REFERENCE_ACTION_NAMES, M)
    np.testing.assert_allclose(mapped.linear_mps, linear)
    np.testing.assert_allclose(mapped.angular_radps, angular)
    assert mapped.gripper_position_m == gripper
    assert len(mapped.reasons) == reasons


def test_sim_scale_and_custom_threshold() -> None:
    mapped = map_action(np.array([1, 0, 0, 0, 0, 0, 0.3]), REFERENCE_ACTION_NAMES,
                        ActionMapping(linear_scale_mps=0.5, gripper_threshold=0.2))  # fmt: skip
    assert mapped.linear_mps[0] == 0.5 and mapped.gripper_position_m == 0.0


def test_non_finite_values_pass_through_for_the_safety_layer() -> None:
    mapped = map_action(np.array([np.nan, 0, 0, 0, 0, 0, np.inf]), REFERENCE_ACTION_NAMES, M)
    assert np.isnan(mapped.linear_mps[0]) and not np.isfinite(mapped.gripper_position_m)


def test_wrong_layout_is_refused() -> None:
    with pytest.raises(ValueError, match="reference layout"):
        map_action(np.zeros(7), ("a",) * 7, M)
    with pytest.raises(ValueError, match="7 values"):
        map_action(np.zeros(6), REFERENCE_ACTION_NAMES, M)
