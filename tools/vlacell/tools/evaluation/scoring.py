"""Scoring a trial from the twin's privileged signals, and the report's statistics. Pure functions.

A trial is watched through ``sim.task`` (per cube: held between both finger pads off the table; resting inside
the box) and ``sim.scene`` (object poses), on the cell's clock. The reference's definitions:

- **pick**: the cube was lifted and kept gripped along the trajectory: held without a break for at least
  :data:`MIN_HOLD_S` of cell time (a recovery counts: any such hold does);
- **place**: the cube ends inside the box (counted over all trials: a failed pick is a failed place);
- **PASP**: place after a successful pick (places among the picked trials).

Per kind of test: ``pick_place`` scores the named cube; ``choice`` (no colour named) scores the cube taken, the
first one held for :data:`MIN_HOLD_S`, and records its colour; ``compliance`` scores the cube taken and whether it
is the named one (``correct``, and ``correct_place`` when the named cube ends in the box); ``found_box`` adds
whether the held cube was carried over the box's footprint (grown by :data:`FOUND_MARGIN_M`).

Below success, how near a policy came (``robot.state``'s TCP against the cube's true pose, in the base frame):
``approach_m``, the closest horizontal distance of the TCP to the cube over the trial; ``closed_at_m``, the closest
horizontal distance at which the gripper was closed (its opening under :data:`CLOSED_FRACTION` of the trial's
widest), with ``closed_above_m``, the TCP's height above the cube's centre at that moment. The cube is the trial's
named one, or the nearest cube when none is named. A learning curve whose place rate is still 0 shows progress
in these.
"""

from __future__ import annotations

import heapq
import math
import statistics
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from vlacell.contracts.messages import RobotState, SceneState, TaskStatus
from vlacell.tools.evaluation.plan import Score, Trial

#: a pick needs the cube held without a break for this long (s of cell time)
MIN_HOLD_S = 1.0
#: "found the box": the held cube's centre came within the box footprint grown by this (m)
FOUND_MARGIN_M = 0.02
#: the gripper counts as closed when its opening is under this fraction of the widest seen in the trial
CLOSED_FRACTION = 0.9
#: "closed near the cube": within this horizontal distance of its centre (m)
NEAR_M = 0.03
#: the normal quantile of a two-sided 95 % interval
Z95 = 1.959963984540054


@dataclass
class TrialWatch:
    """Follows one trial's signals (feed :meth:`task`, :meth:`scene` and :meth:`robot` in stamp order, e.g.
    through :class:`StampOrder`) and scores it. Samples stamped before ``start_ns``, after ``end_ns`` (the time
    limit; None: none) or after the task was done (:meth:`done` became true: the trial ends there) are ignored:
    what the cell did while the episode was being stopped does not count."""

    trial: Trial
    start_ns: int
    end_ns: int | None = None
    _held_since: dict[str, int] = field(default_factory=dict)
    _held_long: set[str] = field(default_factory=set)
    taken: str | None = None
    found_box: bool = False
    _in_box_since: dict[str, int] = field(default_factory=dict)
    in_box: dict[str, bool] = field(default_factory=dict)
    last_ns: int = 0
    _box_xy: tuple[float, float] | None = None
    _cubes: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    _widest_m: float = 0.0
    approach_m: float | None = None
    closed_at_m: float | None = None
    closed_above_m: float | None = None
    #: the stamp of the task sample at which :meth:`done` became true
    ended_ns: int | None = None

    def _counts(self, stamp_ns: int) -> bool:
        return (
            stamp_ns >= self.start_ns
            and (self.end_ns is None or stamp_ns <= self.end_ns)
            and (self.ended_ns is None or stamp_ns <= self.ended_ns)
        )

    def task(self, status: TaskStatus) -> None:
        """A ``sim.task`` sample (its stamp is the cell's time)."""
        now = status.header.stamp_ns
        if not self._counts(now):
            return
        self.last_ns = max(self.last_ns, now)
        for color, held in status.grasped.items():
            if held:
                since = self._held_since.setdefault(color, now)
                if now - since >= MIN_HOLD_S * 1e9 and color not in self._held_long:
                    self._held_long.add(color)
                    if self.taken is None:
                        self.taken = color
            else:
                self._held_since.pop(color, None)
        for color, inside in status.in_box.items():
            self.in_box[color] = inside
            if inside:
                self._in_box_since.setdefault(color, now)
            else:
                self._in_box_since.pop(color, None)
        if self.ended_ns is None and self.done():
            self.ended_ns = now

    def scene(self, scene: SceneState) -> None:
        """A ``sim.scene`` sample: is a held cube over the box?"""
        if not self._counts(scene.header.stamp_ns):
            return
        self._cubes = {o.color: o.position_m for o in scene.objects if o.kind == "cube"}
        box = next((o for o in scene.objects if o.kind == "box"), None)
        if box is None:
            return
        self._box_xy = (box.position_m[0], box.position_m[1])
        # the box as seen (its planned shape and yaw, at its observed centre)
        seen = self.trial.scenario.box.model_copy(update={"position_m": self._box_xy})
        for obj in scene.objects:
            if obj.kind != "cube" or obj.color not in self._held_since:
                continue
            if seen.covers(obj.position_m[0], obj.position_m[1], margin_m=FOUND_MARGIN_M):
                self.found_box = True

    def robot(self, state: RobotState) -> None:
        """A ``robot.state`` sample: the TCP's horizontal distance to the cube (against the latest scene), and
        whether the gripper is closed there. Samples before the trial start or before its first scene are
        ignored."""
        if not self._counts(state.header.stamp_ns):
            return
        opening_m = state.gripper_position_m
        self._widest_m = max(self._widest_m, opening_m)
        named = self.trial.target
        if named is not None:
            cubes = [self._cubes[named]] if named in self._cubes else []
        else:
            cubes = list(self._cubes.values())
        if not cubes:
            return
        x, y, z = state.tcp_position_m
        cube = min(cubes, key=lambda c: math.hypot(x - c[0], y - c[1]))
        distance_m = math.hypot(x - cube[0], y - cube[1])
        if self.approach_m is None or distance_m < self.approach_m:
            self.approach_m = distance_m
        closed = opening_m < CLOSED_FRACTION * self._widest_m
        if closed and (self.closed_at_m is None or distance_m < self.closed_at_m):
            self.closed_at_m = distance_m
            self.closed_above_m = z - cube[2]

    @property
    def scored_cube(self) -> str | None:
        """The cube this trial is scored on: the named one, or (no colour named / compliance) the one taken."""
        if self.trial.score in (Score.CHOICE, Score.COMPLIANCE):
            return self.taken
        return self.trial.target

    def done(self) -> bool:
        """The task is over early: the scored cube (any cube, while none was taken yet) rests in the box for
        ``success_hold_s`` and nothing is held."""
        if self._held_since:  # a cube is still held
            return False
        hold_ns = self.trial.success_hold_s * 1e9
        candidates = [self.scored_cube] if self.scored_cube else list(self._in_box_since)
        return any(
            c in self._in_box_since and self.last_ns - self._in_box_since[c] >= hold_ns for c in candidates
        )

    def result(self) -> TrialScore:
        """The trial's score now (call at the end)."""
        cube = self.scored_cube
        picked = cube is not None and cube in self._held_long
        placed = cube is not None and self.in_box.get(cube, False)
        target = self.trial.target
        return TrialScore(
            picked=picked,
            placed=placed,
            taken=self.taken,
            correct=None if self.trial.score is not Score.COMPLIANCE else self.taken == target,
            correct_place=None
            if self.trial.score is not Score.COMPLIANCE
            else bool(self.in_box.get(target or "")),
            found_box=self.found_box if self.trial.score is Score.FOUND_BOX else None,
            duration_s=max(0, self.last_ns - self.start_ns) / 1e9,
            approach_m=self.approach_m,
            closed_at_m=self.closed_at_m,
            closed_above_m=self.closed_above_m,
        )


class StampOrder:
    """Releases the samples of several streams in stamp order. Each stream arrives in its own stamp order, but how
    the streams interleave on arrival is the host's doing; a sample goes out once every stream has shown one at
    least as new (or at :meth:`flush`), ties in the order the streams were named. So a trial scored from the
    same cell behaviour gives the same figures whatever the timing of its delivery. Not thread-safe (one
    event loop)."""

    def __init__(self, streams: tuple[str, ...]) -> None:
        self._rank = {name: i for i, name in enumerate(streams)}
        self._newest: dict[str, int] = {}
        self._held: list[tuple[int, int, int, str, object]] = []
        self._count = 0

    def add(self, stream: str, stamp_ns: int, item: object) -> None:
        """Queue ``item`` of ``stream`` (a name given at construction) stamped ``stamp_ns``."""
        self._newest[stream] = max(stamp_ns, self._newest.get(stream, stamp_ns))
        self._count += 1
        heapq.heappush(self._held, (stamp_ns, self._rank[stream], self._count, stream, item))

    def newest(self, stream: str) -> int | None:
        """The newest stamp seen on ``stream`` (None before its first sample)."""
        return self._newest.get(stream)

    def ready(self) -> list[tuple[str, object]]:
        """The samples every stream has caught up with, oldest first, as (stream, item)."""
        if len(self._newest) < len(self._rank):
            return []
        mark = min(self._newest.values())
        out = []
        while self._held and self._held[0][0] <= mark:
            _, _, _, stream, item = heapq.heappop(self._held)
            out.append((stream, item))
        return out

    def flush(self) -> list[tuple[str, object]]:
        """Every sample still held, oldest first (the end of the trial: nothing older will come)."""
        out = [(stream, item) for _, _, _, stream, item in sorted(self._held)]
        self._held.clear()
        return out


@dataclass(frozen=True)
class TrialScore:
    """What a trial scored (``None``: not measured for this kind of test)."""

    picked: bool
    placed: bool
    taken: str | None
    correct: bool | None
    correct_place: bool | None
    found_box: bool | None
    duration_s: float
    #: closest horizontal TCP-to-cube distance (m); None when no robot state was seen
    approach_m: float | None = None
    #: closest horizontal TCP-to-cube distance with the gripper closed (m); None when it never closed
    closed_at_m: float | None = None
    #: the TCP's height above the cube's centre at ``closed_at_m`` (m)
    closed_above_m: float | None = None


@dataclass(frozen=True)
class Rate:
    """``k`` of ``n`` with its 95 % Wilson interval, in percent."""

    k: int
    n: int

    @property
    def percent(self) -> float | None:
        return None if self.n == 0 else 100.0 * self.k / self.n

    @property
    def interval(self) -> tuple[float, float] | None:
        """The 95 % Wilson score interval (%)."""
        low_high = wilson(self.k, self.n)
        return None if low_high is None else (100.0 * low_high[0], 100.0 * low_high[1])

    def as_dict(self) -> dict[str, object]:
        interval = self.interval
        return {"k": self.k, "n": self.n, "percent": _r(self.percent),
                "ci95": None if interval is None else [_r(interval[0]), _r(interval[1])]}  # fmt: skip


def _r(value: float | None) -> float | None:
    return None if value is None else round(value, 2)


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float] | None:
    """The Wilson score interval of ``k`` successes in ``n`` trials (fractions). ``None`` for ``n == 0``.

    Raises ``ValueError`` unless ``0 <= k <= n``."""
    if not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return None
    p = k / n
    denominator = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denominator
    return (max(0.0, centre - half), min(1.0, centre + half))


@dataclass(frozen=True)
class Rates:
    """The rates of a set of trials: pick, place, PASP, and the kind-specific ones."""

    n: int
    pick: Rate
    place: Rate
    pasp: Rate
    extra: dict[str, Rate]

    def as_dict(self) -> dict[str, object]:
        return {"n": self.n, "pick": self.pick.as_dict(), "place": self.place.as_dict(),
                "pasp": self.pasp.as_dict(), **{k: v.as_dict() for k, v in self.extra.items()}}  # fmt: skip


def approach_summary(scores: Sequence[TrialScore]) -> dict[str, Any]:
    """How near the trials came to the cube, over those that measured it: ``measured`` trials, the closest
    approach in cm (median, min, max), the distance at which the gripper closed in cm (median over the trials that
    closed it), and ``closed_near``: trials whose gripper closed within :data:`NEAR_M` of the cube (a rate with its
    Wilson interval). Empty values (None) when nothing was measured."""
    measured = [s for s in scores if s.approach_m is not None]
    approach_cm = sorted(100.0 * s.approach_m for s in measured if s.approach_m is not None)
    closed_cm = [100.0 * s.closed_at_m for s in measured if s.closed_at_m is not None]
    near = sum(1 for s in measured if s.closed_at_m is not None and s.closed_at_m <= NEAR_M)
    return {
        "measured": len(measured),
        "approach_cm": None if not approach_cm else {
            "median": _r(statistics.median(approach_cm)), "min": _r(approach_cm[0]), "max": _r(approach_cm[-1])},
        "closed_at_cm_median": _r(statistics.median(closed_cm)) if closed_cm else None,
        "closed_near": Rate(near, len(measured)).as_dict(),
    }  # fmt: skip


def rates(scores: Sequence[TrialScore], cube_colors: Iterable[str] = ()) -> Rates:
    """Pick / place / PASP of ``scores``; plus ``correct`` and ``correct_place`` (compliance), ``found_box``, and
    ``taken_<colour>`` for each of ``cube_colors`` (which cube was taken, among the trials)."""
    n = len(scores)
    picked = [s for s in scores if s.picked]
    extra: dict[str, Rate] = {}
    for name in ("correct", "correct_place", "found_box"):
        measured = [getattr(s, name) for s in scores if getattr(s, name) is not None]
        if measured:
            extra[name] = Rate(sum(bool(m) for m in measured), len(measured))
    for color in cube_colors:
        extra[f"taken_{color}"] = Rate(sum(s.taken == color for s in scores), n)
    return Rates(
        n=n,
        pick=Rate(len(picked), n),
        place=Rate(sum(s.placed for s in scores), n),
        pasp=Rate(sum(s.placed for s in picked), len(picked)),
        extra=extra,
    )
