"""When the camera service publishes a frame set: on its own output tick, or as soon as the frames are there.

Two timings (setting ``frame_set_timing``):

- ``tick``: a set every ``1 / output_rate_hz`` on an absolute schedule, whatever the cameras' phase. A frame
  waits for the next tick: up to a whole period, half a period on average.
- ``arrival`` (the default): a set as soon as every required camera has a frame newer than the one in the last
  set, so a frame set leaves the moment its last frame is processed. Two bounds keep it a stream of the
  configured rate:

  - at most ``output_rate_hz`` / :data:`MIN_GAP_PERIODS` sets per second: sets are at least that many periods
    apart (cameras faster than the output rate are sampled, not passed through);
  - at least one set :data:`FALLBACK_PERIODS` periods after the last, complete or not (a stalled, failed or
    slow required camera costs half a period, never the whole stream: the set then says what is missing, by the
    rules of :mod:`vlacell.camera.sync`).

  "Every camera has a new frame" alone can lock into the wrong phase: cameras captured together (the twin's,
  hardware-triggered ones) arrive one after the other, and a set that left on the first camera's frame of a
  cycle holds the others' frames of the cycle before (a whole period old), and so does every set after it.
  :func:`wait_gain_ns` catches that: when waiting for the next frame of the cameras that lag the newest by more
  than half a period would make the set's oldest frame younger by :data:`WAIT_GAIN_PERIODS` or more, the set
  waits for them (within the same bounds).

Pure arithmetic on one clock's nanoseconds (the service's clock: the host's, or the cell's while a twin runs);
no threads, no I/O.
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import StrEnum


class FrameSetTiming(StrEnum):
    """When frame sets are published (see the module docstring)."""

    TICK = "tick"
    ARRIVAL = "arrival"


#: arrival timing: the shortest time between two sets, in output periods (caps the rate at 4/3 of the output's)
MIN_GAP_PERIODS = 0.75
#: arrival timing: the longest time between two sets, in output periods (a set goes out then, complete or not)
FALLBACK_PERIODS = 1.5


def arrival_wait_ns(now_ns: int, last_ns: int, fresh: bool, period_ns: int) -> int:
    """Arrival timing: how long to wait before publishing the next set, in ns of the clock; 0 = publish now.

    ``last_ns`` is when the last set went out (the loop's start before the first), ``fresh`` whether every
    required camera has a frame newer than the one in that set, ``period_ns`` the output period. A fresh set
    goes out once :data:`MIN_GAP_PERIODS` have passed; any set once :data:`FALLBACK_PERIODS` have. Waiting for
    a stale set means waiting for an arrival, or for the fallback, whichever comes first.

    Raises ``ValueError`` for a period that is not positive."""
    if period_ns <= 0:
        raise ValueError(f"the output period must be positive, not {period_ns} ns")
    elapsed_ns = now_ns - last_ns
    due_ns = round((MIN_GAP_PERIODS if fresh else FALLBACK_PERIODS) * period_ns)
    return max(0, due_ns - elapsed_ns)


#: arrival timing: the gain (in output periods) in the set's oldest capture that makes a set wait for lagging
#: cameras' next frames (smaller gains are not worth delaying the set: camera phases are what they are)
WAIT_GAIN_PERIODS = 0.25


def wait_gain_ns(captures_ns: Sequence[int], period_ns: int) -> int:
    """How much younger (ns) the oldest frame of the set would be if it waited for the next frame of every
    camera lagging the newest capture by more than half a period, each expected one period after its last.

    ``captures_ns``: the capture times of the required cameras' newest frames (one clock). Publishing now, the
    set's age is ``now - oldest``; after the wait, ``arrival - new oldest``; the transport delay is common to
    both, so the gain is ``newest - oldest - (last lagging arrival - new oldest)`` (an arrival no sooner than the
    newest capture), never below 0. Cameras in
    the same phase as the newest give 0; evenly spread phases give 0 (no waiting helps them)."""
    if period_ns <= 0:
        raise ValueError(f"the output period must be positive, not {period_ns} ns")
    if len(captures_ns) < 2:
        return 0
    newest, oldest = max(captures_ns), min(captures_ns)
    lagging = [c + period_ns for c in captures_ns if newest - c > period_ns // 2]
    if not lagging:
        return 0
    keeping = [c for c in captures_ns if newest - c <= period_ns // 2]
    new_oldest = min(keeping + lagging)
    arrival = max(*lagging, newest)  # a frame expected before now (a camera far behind) cannot come sooner
    return max(0, (newest - oldest) - (arrival - new_oldest))
