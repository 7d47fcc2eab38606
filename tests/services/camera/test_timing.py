"""When a frame set goes out under arrival timing: table-driven, one clock's nanoseconds, no threads."""

from __future__ import annotations

import pytest

from vlacell.camera.timing import (
    FALLBACK_PERIODS,
    MIN_GAP_PERIODS,
    WAIT_GAIN_PERIODS,
    arrival_wait_ns,
    wait_gain_ns,
)

PERIOD_NS = 33_333_333  # 30 Hz
GAP_NS = round(MIN_GAP_PERIODS * PERIOD_NS)
FALLBACK_NS = round(FALLBACK_PERIODS * PERIOD_NS)

CASES = [
    # (elapsed since the last set, every required camera fresh, expected wait)
    pytest.param(0, True, GAP_NS, id="fresh right after a set: the minimum gap first"),
    pytest.param(GAP_NS - 1, True, 1, id="fresh, one ns before the gap"),
    pytest.param(GAP_NS, True, 0, id="fresh at the gap: now"),
    pytest.param(32_000_000, True, 0, id="fresh one twin frame (32 ms) later: now"),
    pytest.param(0, False, FALLBACK_NS, id="stale right after a set: the fallback at most"),
    pytest.param(GAP_NS, False, FALLBACK_NS - GAP_NS, id="stale past the gap: still the fallback"),
    pytest.param(FALLBACK_NS - 1, False, 1, id="stale, one ns before the fallback"),
    pytest.param(FALLBACK_NS, False, 0, id="stale at the fallback: now, complete or not"),
    pytest.param(10 * PERIOD_NS, False, 0, id="long after (a stalled loop): now, not negative"),
]


@pytest.mark.parametrize(("elapsed_ns", "fresh", "wait_ns"), CASES)
def test_wait(elapsed_ns: int, fresh: bool, wait_ns: int) -> None:
    start_ns = 1_700_000_000_000_000_000
    assert arrival_wait_ns(start_ns + elapsed_ns, start_ns, fresh, PERIOD_NS) == wait_ns


def test_the_bounds_keep_the_rate_between_two_thirds_and_four_thirds_of_the_output() -> None:
    assert (FALLBACK_PERIODS, MIN_GAP_PERIODS) == (1.5, 0.75)
    assert GAP_NS < 32_000_000 < FALLBACK_NS, "the twin's 32/40 ms frame spacing passes at once"


@pytest.mark.parametrize("period_ns", [0, -1])
def test_a_period_that_is_not_positive_is_refused(period_ns: int) -> None:
    with pytest.raises(ValueError, match="must be positive"):
        arrival_wait_ns(0, 0, True, period_ns)


MS = 1_000_000
GAIN_CASES = [
    # (capture times of the required cameras' newest frames, ms, with a 100 ms period; expected gain, ms)
    pytest.param((0,), 0, id="one camera: nothing to wait for"),
    pytest.param((100, 100, 100), 0, id="one cohort (the twin renders all three in a tick)"),
    pytest.param(
        (100, 0, 0), 100, id="a cohort out of phase: two cameras' frames a period behind the third's"
    ),
    pytest.param((100, 60, 55), 0, id="within half a period: not lagging"),
    pytest.param((67, 33, 0), 0, id="phases spread evenly: waiting cannot make the set younger"),
    pytest.param((60, 0), 20, id="two phases 0.6 period apart: a small gain (0.2 period)"),
    pytest.param(
        (100, 100, -200), 100, id="one camera three periods behind: its next frame, one period younger"
    ),
]


@pytest.mark.parametrize(("captures_ms", "gain_ms"), GAIN_CASES)
def test_wait_gain(captures_ms: tuple[int, ...], gain_ms: int) -> None:
    captures = [1_700_000_000_000_000_000 + c * MS for c in captures_ms]
    assert wait_gain_ns(captures, 100 * MS) == gain_ms * MS


def test_the_twin_out_of_phase_waits_and_in_phase_does_not() -> None:
    """At 30 Hz: the lagging twin cameras are worth the wait (40 ms > a quarter period), a cohort is not."""
    threshold = WAIT_GAIN_PERIODS * PERIOD_NS
    assert wait_gain_ns([100 * MS, 60 * MS, 60 * MS], PERIOD_NS) >= threshold
    assert wait_gain_ns([100 * MS, 100 * MS, 100 * MS], PERIOD_NS) < threshold
    with pytest.raises(ValueError, match="must be positive"):
        wait_gain_ns([0, 1], 0)
