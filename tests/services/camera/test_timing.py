"""When a frame set goes out under arrival timing: table-driven, one clock's nanoseconds, no threads."""

from __future__ import annotations

import pytest

from vlacell.camera.timing import FALLBACK_PERIODS, MIN_GAP_PERIODS, arrival_wait_ns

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
