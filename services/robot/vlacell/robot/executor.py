"""The action executor: a time-indexed queue of action steps from policy chunks, consumed at the control rate.

Each chunk carries per-step target times. Step ``i`` applies from its target time until the next step's (the
last one for one step period). Overlapping chunks are merged step by step (a new step and a queued one whose
target times are within half a step period of each other) with one of LeRobot's aggregation rules:

========================  =========================  =====================================
strategy                  merged action              use
========================  =========================  =====================================
``weighted_average``      0.3 old + 0.7 new          default: smooth, follows the newest
``latest_only``           new                        most reactive
``average``               0.5 old + 0.5 new
``conservative``          0.7 old + 0.3 new          smoothest
``temporal_ensemble``     every prediction of the    ACT's temporal ensembling: with
                          step, weighted             re-planning every step or two, the
                          ``exp(-m i)``, ``i = 0``   mean of all the chunks that predicted
                          the oldest                 this step (``m`` = 0.01: near uniform)
========================  =========================  =====================================

The first four fold the queued step and the new one with fixed weights, so a step predicted ``n`` times keeps
``0.3^(n-1)`` of its first prediction under ``weighted_average``. ``temporal_ensemble`` keeps each step's sum of
weights and count of predictions, so the merged action is exactly ``sum_i w_i a_i / sum_i w_i`` over every chunk
that covered the step, as in ACT (Zhao et al. 2023), computed one chunk at a time.

Queued steps inside the new chunk's time span that have no partner are superseded (removed). Steps whose time
has passed before they were ever applied are dropped and counted. Thread-safe: chunks are added from the event
loop, steps are taken by the control thread; one lock guards the queue. Times are ns on the caller's clock.
"""

from __future__ import annotations

import bisect
import math
import threading
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np

Action = np.ndarray[Any, np.dtype[np.float64]]


class MergeStrategy(StrEnum):
    """How overlapping steps of two chunks are combined (see the module docstring)."""

    WEIGHTED_AVERAGE = "weighted_average"
    LATEST_ONLY = "latest_only"
    AVERAGE = "average"
    CONSERVATIVE = "conservative"
    TEMPORAL_ENSEMBLE = "temporal_ensemble"


#: (weight of the queued step, weight of the new step) of the fixed-weight strategies
WEIGHTS: dict[MergeStrategy, tuple[float, float]] = {
    MergeStrategy.WEIGHTED_AVERAGE: (0.3, 0.7),
    MergeStrategy.LATEST_ONLY: (0.0, 1.0),
    MergeStrategy.AVERAGE: (0.5, 0.5),
    MergeStrategy.CONSERVATIVE: (0.7, 0.3),
}


@dataclass(frozen=True)
class Step:
    """One action step: its target time, its action vector, the observation stamp of its chunk and when that
    chunk was received (ns, the caller's clock; None when the caller did not say). ``predictions``: how many
    chunks predicted it; ``weight_sum``: the sum of their ensemble weights (``temporal_ensemble``)."""

    stamp_ns: int
    action: Action
    chunk_stamp_ns: int
    chunk_received_ns: int | None = None
    predictions: int = 1
    weight_sum: float = 1.0


def merge(
    strategy: MergeStrategy, queued: Step, new: Action, ensemble_coefficient: float
) -> tuple[Action, int, float]:
    """The action of ``queued`` merged with a newer prediction ``new`` of the same step; with the step's count of
    predictions and sum of weights after it (see the module docstring)."""
    predictions = queued.predictions + 1
    if strategy is MergeStrategy.TEMPORAL_ENSEMBLE:
        weight = math.exp(-ensemble_coefficient * queued.predictions)  # the new one is the n-th, from 0
        total = queued.weight_sum + weight
        return (queued.weight_sum * queued.action + weight * new) / total, predictions, total
    w_old, w_new = WEIGHTS[strategy]
    return w_old * queued.action + w_new * new, predictions, 1.0


@dataclass(frozen=True)
class AddResult:
    """What :meth:`ActionExecutor.add_chunk` did: steps queued, merged into queued ones, dropped as past."""

    queued: int
    merged: int
    dropped_past: int
    superseded: int


class ActionExecutor:
    """Time-indexed action queue. See the module docstring for semantics and threading."""

    def __init__(
        self,
        strategy: MergeStrategy = MergeStrategy.WEIGHTED_AVERAGE,
        request_threshold: float = 0.5,
        ensemble_coefficient: float = 0.01,
    ) -> None:
        """``ensemble_coefficient``: ``m`` of ``temporal_ensemble`` (1 / predictions; >= 0, 0 is the plain mean).
        Raises ``ValueError`` for a threshold outside [0, 1] or a negative or non-finite coefficient."""
        if not 0.0 <= request_threshold <= 1.0:
            raise ValueError("request_threshold is a fraction of the chunk size in [0, 1]")
        if not (math.isfinite(ensemble_coefficient) and ensemble_coefficient >= 0.0):
            raise ValueError(f"ensemble_coefficient must be finite and >= 0, got {ensemble_coefficient}")
        self.strategy = strategy
        self.ensemble_coefficient = ensemble_coefficient
        self.request_threshold = request_threshold
        self._lock = threading.Lock()
        self._steps: list[Step] = []  # sorted by stamp, all in the future of the current step
        self._current: Step | None = None
        self._current_until_ns = 0
        self._period_ns = 0
        self._chunk_size = 0
        self.dropped_late = 0
        self.applied = 0

    def add_chunk(self, target_stamps_ns: np.ndarray[Any, Any], actions: np.ndarray[Any, Any], chunk_stamp_ns: int,
                  now_ns: int, received_ns: int | None = None) -> AddResult:  # fmt: skip
        """Queue a chunk. ``target_stamps_ns`` int (T,) strictly increasing, ``actions`` (T, D); ``received_ns``
        (when the chunk arrived) travels with its steps (:attr:`Step.chunk_received_ns`), merged ones included.

        Raises ``ValueError`` for mismatched shapes, non-increasing stamps or non-finite actions (the message
        model already guarantees these on the wire; this guards in-process callers).
        """
        stamps = np.asarray(target_stamps_ns, dtype=np.int64)
        acts = np.asarray(actions, dtype=np.float64)
        if acts.ndim != 2 or stamps.shape != (acts.shape[0],) or acts.shape[0] == 0:
            raise ValueError(
                f"chunk needs (T,) stamps and (T, D) actions, got {stamps.shape} and {acts.shape}"
            )
        if np.any(np.diff(stamps) <= 0) or not np.isfinite(acts).all():
            raise ValueError("chunk stamps must increase strictly and actions be finite")
        period = int(np.median(np.diff(stamps))) if len(stamps) > 1 else self._period_ns or 33_333_333
        with self._lock:
            self._period_ns = period
            self._chunk_size = len(stamps)
            keep = stamps >= now_ns - period // 2
            dropped = int((~keep).sum())
            self.dropped_late += dropped  # past on arrival: never applied either
            stamps, acts = stamps[keep], acts[keep]
            if len(stamps) == 0:
                return AddResult(0, 0, dropped, 0)
            tolerance = period // 2
            span_lo, span_hi = int(stamps[0]) - tolerance, int(stamps[-1]) + tolerance
            old = [s for s in self._steps if span_lo <= s.stamp_ns <= span_hi]
            outside = [s for s in self._steps if not span_lo <= s.stamp_ns <= span_hi]
            old_stamps = [s.stamp_ns for s in old]
            merged_count, used = 0, set()
            new_steps: list[Step] = []
            for stamp, action in zip(stamps.tolist(), acts, strict=True):
                i = bisect.bisect_left(old_stamps, stamp - tolerance)
                partner = old[i] if i < len(old) and abs(old[i].stamp_ns - stamp) <= tolerance else None
                predictions, weight_sum = 1, 1.0
                if partner is not None and i not in used:
                    used.add(i)
                    merged_count += 1
                    action, predictions, weight_sum = merge(
                        self.strategy, partner, action, self.ensemble_coefficient
                    )
                new_steps.append(Step(stamp, np.asarray(action, dtype=np.float64), chunk_stamp_ns,
                                      received_ns, predictions, weight_sum))  # fmt: skip
            self._steps = sorted(outside + new_steps, key=lambda s: s.stamp_ns)
            return AddResult(len(new_steps), merged_count, dropped, len(old) - len(used))

    def due(self, now_ns: int) -> Step | None:
        """The step to apply at ``now_ns`` (control thread), or ``None`` when nothing is valid now."""
        with self._lock:
            skipped = -1
            while self._steps and self._steps[0].stamp_ns <= now_ns:
                self._current = self._steps.pop(0)
                nxt = self._steps[0].stamp_ns if self._steps else self._current.stamp_ns + self._period_ns
                self._current_until_ns = nxt
                skipped += 1
            if skipped > 0:
                self.dropped_late += skipped
            if skipped >= 0:
                self.applied += 1
            if self._current is not None and now_ns >= self._current_until_ns:
                self._current = None
            return self._current

    def remaining_steps(self, now_ns: int) -> int:
        """Steps queued after ``now_ns``."""
        with self._lock:
            return sum(1 for s in self._steps if s.stamp_ns > now_ns)

    def needs_chunk(self, now_ns: int) -> bool:
        """True when the queue fell to or below ``request_threshold`` of the last chunk's size (or holds nothing)."""
        with self._lock:
            if self._chunk_size == 0:
                return True
            remaining = sum(1 for s in self._steps if s.stamp_ns > now_ns)
            return remaining / self._chunk_size <= self.request_threshold

    def current_chunk_stamp_ns(self) -> int:
        """Observation stamp of the chunk being executed (0 if none)."""
        with self._lock:
            return self._current.chunk_stamp_ns if self._current is not None else 0

    def remaining_s(self, now_ns: int) -> float:
        """Seconds of queued motion left after ``now_ns``."""
        with self._lock:
            end = self._steps[-1].stamp_ns + self._period_ns if self._steps else self._current_until_ns
            return max(0.0, (end - now_ns) / 1e9)

    def clear(self) -> int:
        """Drop everything queued (a teleop command or a stop preempts the policy). Returns the count dropped."""
        with self._lock:
            count = len(self._steps) + (self._current is not None)
            self._steps.clear()
            self._current = None
            self._chunk_size = 0
            return count
