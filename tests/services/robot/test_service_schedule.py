"""The twin's periodic streams (cameras, scene) on the control tick's grid: pure arithmetic, no process."""

from __future__ import annotations

import itertools

import pytest

from vlacell.robot.service import next_due_ns

TICK_NS, CAMERA_NS = 8_000_000, 33_333_333  # the twin's control tick, a 30 Hz camera


@pytest.mark.parametrize(
    ("due_ns", "now_ns", "next_ns"),
    [
        (None, 0, CAMERA_NS),  # the first frame: one period from now
        (CAMERA_NS, 5 * TICK_NS, 2 * CAMERA_NS),  # sent on the tick after its time: the schedule holds
        (2 * CAMERA_NS, 9 * TICK_NS, 3 * CAMERA_NS),
        (CAMERA_NS, CAMERA_NS + 2 * CAMERA_NS, 4 * CAMERA_NS),  # a whole period behind: from now, no burst
        (None, 7, 7 + CAMERA_NS),  # an out-of-schedule send (a held twin's re-send) restarts the schedule
    ],
)
def test_twin_streams_keep_their_period_on_the_tick_grid(
    due_ns: int | None, now_ns: int, next_ns: int
) -> None:
    assert next_due_ns(due_ns, now_ns, CAMERA_NS) == next_ns


def test_a_30_hz_camera_on_8_ms_ticks_renders_at_30_hz_not_25() -> None:
    sends, due = [], None
    for tick in range(1, 1 + 125 * 4):  # 4 s of ticks
        now = tick * TICK_NS
        if due is None or now >= due:
            sends.append(now)
            due = next_due_ns(due, now, CAMERA_NS)
    gaps = {b - a for a, b in itertools.pairwise(sends)}
    assert len(sends) in (120, 121) and gaps == {32_000_000, 40_000_000}  # 30 Hz on average, on the grid
