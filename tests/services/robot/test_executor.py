"""The action executor: timed steps, merging of overlapping chunks, dropping of past steps."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from vlacell.robot.executor import WEIGHTS, ActionExecutor, MergeStrategy

P = 33_333_333  # 30 Hz step period, ns


def chunk(
    start_ns: int, n: int, value: float, dims: int = 2
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    stamps = start_ns + np.arange(n, dtype=np.int64) * P
    return stamps, np.full((n, dims), value)


def test_steps_apply_in_time_and_hold_for_one_period() -> None:
    ex = ActionExecutor()
    stamps, actions = chunk(1_000 * P, 3, 0.0)
    actions[:, 0] = [1, 2, 3]
    ex.add_chunk(stamps, actions, chunk_stamp_ns=7, now_ns=stamps[0])
    assert ex.due(stamps[0] - 1) is None
    assert ex.due(stamps[0]).action[0] == 1  # type: ignore[union-attr]
    assert ex.due(stamps[0] + P // 2).action[0] == 1  # type: ignore[union-attr]
    assert ex.due(stamps[1]).action[0] == 2  # type: ignore[union-attr]
    step = ex.due(stamps[2] + P - 1)
    assert step is not None and step.action[0] == 3 and step.chunk_stamp_ns == 7
    assert step.chunk_received_ns is None  # the caller did not say when the chunk came
    assert ex.due(stamps[2] + P) is None, "after its period the last step expires"


def test_steps_whose_time_passed_are_dropped_and_counted() -> None:
    ex = ActionExecutor()
    stamps, actions = chunk(0, 10, 1.0)
    result = ex.add_chunk(stamps, actions, chunk_stamp_ns=0, now_ns=int(stamps[4]))
    assert result.dropped_past == 4 and result.queued == 6
    ex.due(int(stamps[4]))
    step = ex.due(int(stamps[7]))  # the control loop stalled for 3 steps
    assert step is not None and step.stamp_ns == stamps[7]
    assert ex.dropped_late == 4 + 2  # past on arrival (0-3), and steps 5 and 6 never applied


def test_a_chunk_wholly_in_the_past_queues_nothing_and_counts_every_step() -> None:
    ex = ActionExecutor()
    stamps, actions = chunk(0, 10, 1.0)
    result = ex.add_chunk(stamps, actions, chunk_stamp_ns=0, now_ns=int(stamps[-1]) + P)
    assert result.queued == 0 and result.dropped_past == 10
    assert ex.dropped_late == 10
    assert ex.due(int(stamps[-1]) + P) is None


@pytest.mark.parametrize("strategy", list(WEIGHTS), ids=lambda s: s.value)
def test_overlapping_chunks_merge_with_the_strategy(strategy: MergeStrategy) -> None:
    ex = ActionExecutor(strategy)
    old_stamps, old = chunk(0, 10, 1.0)
    ex.add_chunk(old_stamps, old, chunk_stamp_ns=1, now_ns=0, received_ns=1)
    new_stamps, new = chunk(5 * P + 1_000, 10, 3.0)  # same grid, 1 us jitter
    result = ex.add_chunk(new_stamps, new, chunk_stamp_ns=2, now_ns=5 * P, received_ns=5 * P + 3)
    assert result.merged == 5 and result.queued == 10
    w_old, w_new = WEIGHTS[strategy]
    step = ex.due(int(new_stamps[0]))
    assert step is not None and step.action[0] == pytest.approx(w_old * 1.0 + w_new * 3.0)
    assert (
        step.chunk_stamp_ns == 2 and step.chunk_received_ns == 5 * P + 3
    )  # a merged step is the new chunk's
    late = ex.due(int(new_stamps[7]))
    assert late is not None and late.action[0] == pytest.approx(3.0), (
        "beyond the old chunk only new steps exist"
    )


@pytest.mark.parametrize("coefficient", [0.0, 0.01, 0.5])
def test_temporal_ensemble_is_the_weighted_mean_of_every_prediction(coefficient: float) -> None:
    """Four chunks, each one step later, all predict step 3 (and more): the step applied is ACT's
    sum_i exp(-m i) a_i / sum_i exp(-m i) with i = 0 the oldest, however many merges built it."""
    ex = ActionExecutor(MergeStrategy.TEMPORAL_ENSEMBLE, ensemble_coefficient=coefficient)
    values = [1.0, 5.0, -2.0, 7.0]
    for k, value in enumerate(values):
        ex.add_chunk(*chunk(k * P, 8, value), chunk_stamp_ns=k, now_ns=k * P)
    weights = np.exp(-coefficient * np.arange(len(values)))
    step = ex.due(3 * P)
    assert step is not None and step.predictions == 4
    assert step.action[0] == pytest.approx(float(weights @ values / weights.sum()))
    assert step.weight_sum == pytest.approx(float(weights.sum()))
    beyond = ex.due(10 * P)  # chunk k covers steps k..k+7: only the last one reaches step 10
    assert beyond is not None and beyond.predictions == 1 and beyond.action[0] == pytest.approx(7.0)


def test_weighted_average_forgets_where_the_ensemble_remembers() -> None:
    """The positive control of the test above: the fixed 0.3 / 0.7 fold of the same four chunks keeps
    0.3^3 of the first prediction, not a quarter."""
    ex = ActionExecutor(MergeStrategy.WEIGHTED_AVERAGE)
    values = [1.0, 5.0, -2.0, 7.0]
    for k, value in enumerate(values):
        ex.add_chunk(*chunk(k * P, 8, value), chunk_stamp_ns=k, now_ns=k * P)
    step = ex.due(3 * P)
    folded = ((1.0 * 0.3 + 5.0 * 0.7) * 0.3 + -2.0 * 0.7) * 0.3 + 7.0 * 0.7
    assert step is not None and step.action[0] == pytest.approx(folded)
    assert folded != pytest.approx(float(np.mean(values)))


@pytest.mark.parametrize("coefficient", [-0.01, float("nan"), float("inf")])
def test_a_bad_ensemble_coefficient_is_refused(coefficient: float) -> None:
    with pytest.raises(ValueError, match="ensemble_coefficient"):
        ActionExecutor(MergeStrategy.TEMPORAL_ENSEMBLE, ensemble_coefficient=coefficient)


def test_unpaired_old_steps_inside_the_new_span_are_superseded() -> None:
    ex = ActionExecutor(MergeStrategy.LATEST_ONLY)
    ex.add_chunk(*chunk(0, 10, 1.0), chunk_stamp_ns=1, now_ns=0)
    new_stamps = np.array([1, 3, 5], dtype=np.int64) * P  # a 15 Hz chunk over a 30 Hz queue
    result = ex.add_chunk(new_stamps, np.full((3, 2), 2.0), chunk_stamp_ns=2, now_ns=0)
    assert (result.merged, result.superseded) == (3, 4)  # old steps 0, 2, 4, 6 lie inside the new span
    seen: list[tuple[int, float]] = []
    for t in range(0, 11 * P, P):
        step = ex.due(t)
        if step is not None and (not seen or seen[-1][0] != step.stamp_ns):
            seen.append((step.stamp_ns, step.action[0]))
    assert [s // P for s, _ in seen] == [1, 3, 5, 7, 8, 9]
    assert [a for _, a in seen] == [2.0, 2.0, 2.0, 1.0, 1.0, 1.0]


def test_needs_chunk_below_threshold_and_when_empty() -> None:
    ex = ActionExecutor(request_threshold=0.5)
    assert ex.needs_chunk(0), "an empty executor asks for its first chunk"
    stamps, actions = chunk(0, 10, 0.0)
    ex.add_chunk(stamps, actions, chunk_stamp_ns=0, now_ns=0)
    assert not ex.needs_chunk(int(stamps[3]))  # 6 of 10 left
    assert ex.needs_chunk(int(stamps[5]))  # 4 of 10 left
    assert ex.remaining_s(int(stamps[5])) == pytest.approx(5 * P / 1e9, rel=1e-6)


def test_clear_preempts_everything() -> None:
    ex = ActionExecutor()
    ex.add_chunk(*chunk(0, 10, 0.0), chunk_stamp_ns=0, now_ns=0)
    ex.due(0)
    assert ex.clear() == 10
    assert ex.due(P) is None


@pytest.mark.parametrize(
    ("stamps", "actions", "error"),
    [
        (np.array([0, 0], np.int64), np.zeros((2, 1)), "increase strictly"),
        (np.array([0, 1], np.int64), np.array([[np.nan], [0.0]]), "finite"),
        (np.array([0], np.int64), np.zeros((2, 1)), "needs"),
        (np.zeros(0, np.int64), np.zeros((0, 1)), "needs"),
    ],
)
def test_bad_chunks_are_refused(stamps: NDArray[Any], actions: NDArray[Any], error: str) -> None:
    with pytest.raises(ValueError, match=error):
        ActionExecutor().add_chunk(stamps, actions, chunk_stamp_ns=0, now_ns=0)
