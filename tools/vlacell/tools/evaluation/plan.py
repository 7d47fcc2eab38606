"""Evaluation suites as data: tests, variants and trials read from YAML, each trial a validated twin scene.

A suite file (``suites/paper.yaml``, ``suites/smoke.yaml`` in this package, or any file of the same layout)
holds tests (T1...), each with variants (one row of the report: "box zone 7", "yellow cube"), each with trials
(one episode each). A variant gives the defaults of its trials (box, cube colours, the prompt's target colour,
the start configuration); a trial gives its cube positions and may override the box and the start, and may add
distractor objects. See the
header of ``suites/paper.yaml`` for the geometry (grid, zone numbering). :func:`load_suite` parses and validates
everything up front: a trial whose scene could not be built (off the table, out of reach, overlapping, a box
outside its zone) is an error naming it, before any cell starts. Pure data: thread-safe.
"""

from __future__ import annotations

import math
from enum import StrEnum
from importlib import resources
from pathlib import Path
from typing import Any, Literal, Self

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from vlacell.contracts.scenario import (
    BOX_GEOMETRY,
    MAX_GRASP_SLIPS,
    Appearance,
    BoxColor,
    BoxShape,
    BoxSpec,
    CubeColor,
    CubeSpec,
    DistractorColor,
    DistractorKind,
    DistractorSpec,
    Scenario,
    zone_centre,
)

_MODEL = ConfigDict(extra="forbid", frozen=True)
#: how far (m) a box may sit from its zone's centre and still be "in" the zone
ZONE_RADIUS_M = 0.10
#: the suites shipped with vlacell (``--suite NAME``)
SHIPPED = ("paper", "smoke")


class SuiteError(ValueError):
    """A suite file is missing, not YAML, or describes a trial that cannot be built (the message says which)."""


class Score(StrEnum):
    """How a test's trials are scored (see :mod:`.scoring`)."""

    PICK_PLACE = "pick_place"  # the named cube: picked, placed
    CHOICE = "choice"  # no colour named: which cube was taken, and placed
    COMPLIANCE = "compliance"  # a colour named among several: the named one taken, and placed
    FOUND_BOX = "found_box"  # pick, carried to the box, placed


class BoxPlacement(BaseModel):
    """Where and which box: a ``zone`` (1-9), the midpoint ``between`` two zones, or an explicit ``at``; its
    ``yaw_deg`` about z (None = 0: walls along the base axes)."""

    model_config = _MODEL

    zone: int | None = Field(default=None, ge=1, le=9)
    between: tuple[int, int] | None = None
    at: tuple[float, float] | None = None
    color: BoxColor | None = None
    shape: BoxShape | None = None
    yaw_deg: float | None = Field(default=None, ge=-180.0, le=180.0)

    def merged(self, override: BoxPlacement | None) -> BoxPlacement:
        """This box with ``override``'s given fields on top (a position given replaces the position)."""
        if override is None:
            return self
        fields = override.model_dump(exclude_unset=True)
        if {"zone", "between", "at"} & set(fields):
            base = self.model_dump(exclude={"zone", "between", "at"}, exclude_unset=True)
        else:
            base = self.model_dump(exclude_unset=True)
        return BoxPlacement(**{**base, **fields})

    def position(self) -> tuple[float, float]:
        """The box centre (m). Raises ``ValueError`` when no position, or more than one, is given."""
        given = [v for v in (self.zone, self.between, self.at) if v is not None]
        if len(given) != 1:
            raise ValueError("a box needs exactly one of zone, between, at")
        if self.zone is not None:
            return zone_centre(self.zone)
        if self.between is not None:
            return zone_centre(*self.between)
        assert self.at is not None
        return self.at

    def label(self) -> str:
        if self.zone is not None:
            return f"zone {self.zone}"
        if self.between is not None:
            return f"between zones {self.between[0]}-{self.between[1]}"
        if self.at is not None:
            return f"({self.at[0]:.2f}, {self.at[1]:.2f}) m"
        return "per trial"


class DistractorPlacement(BaseModel):
    """One distractor of a trial: its ``kind``, ``color`` and ``at`` = [x (m), y (m), yaw (deg)]."""

    model_config = _MODEL

    kind: DistractorKind
    color: DistractorColor
    at: tuple[float, float, float]


class TrialSpec(BaseModel):
    """One trial: ``at`` = [x (m), y (m), yaw (deg)] per cube of the variant (its order); optional overrides
    and ``distractors`` (objects that are not part of the task)."""

    model_config = _MODEL

    at: tuple[tuple[float, float, float], ...] = Field(min_length=1, max_length=5)
    box: BoxPlacement | None = None
    start: str | None = None
    appearance: Appearance | None = None
    distractors: tuple[DistractorPlacement, ...] = ()


class VariantSpec(BaseModel):
    """One report row: the defaults of its trials and the reference's figures for it (%)."""

    model_config = _MODEL

    name: str = Field(min_length=1, max_length=100)
    reference: dict[str, float] = Field(default_factory=dict)
    box: BoxPlacement = BoxPlacement(zone=7)
    cubes: tuple[CubeColor, ...] = Field(default=("green",), min_length=1, max_length=5)
    target: CubeColor | None = "green"
    start: str = "default"
    time_limit_s: float | None = Field(default=None, gt=0.0, le=3600.0)
    grasp_slips: int = Field(default=0, ge=0, le=MAX_GRASP_SLIPS)
    trials: tuple[TrialSpec, ...] = Field(min_length=1)


class TestSpec(BaseModel):
    """One test of the plan (T1...): its variants, how they are scored, and which aggregate it counts in."""

    model_config = _MODEL

    id: str = Field(pattern=r"^[A-Za-z0-9_-]{1,16}$")
    title: str
    group: Literal["ID", "OOD"] | None = None
    score: Score = Score.PICK_PLACE
    variants: tuple[VariantSpec, ...] = Field(min_length=1)


class Reference(BaseModel):
    """The reference's published figures: where from, and its aggregates (group -> metric -> %)."""

    model_config = _MODEL

    source: str = ""
    aggregates: dict[str, dict[str, float]] = Field(default_factory=dict)


class SuiteSpec(BaseModel):
    """A whole suite file."""

    model_config = _MODEL

    name: str = Field(pattern=r"^[A-Za-z0-9_-]{1,32}$")
    title: str = ""
    time_limit_s: float = Field(default=40.0, gt=0.0, le=3600.0)
    success_hold_s: float = Field(default=0.5, ge=0.0, le=60.0)
    starts: dict[str, tuple[float, float, float, float, float, float]]
    reference: Reference = Reference()
    tests: tuple[TestSpec, ...] = Field(min_length=1)

    @model_validator(mode="after")
    def _check(self) -> Self:
        ids = [t.id for t in self.tests]
        if len(set(ids)) != len(ids):
            raise ValueError(f"test ids must be unique, got {ids}")
        for test in self.tests:
            names = [v.name for v in test.variants]
            if len(set(names)) != len(names):
                raise ValueError(f"{test.id}: variant names must be unique, got {names}")
        return self


class Trial(BaseModel):
    """A trial ready to run: its id (``T1/box zone 1/03``), scene, prompt, target and limits."""

    model_config = _MODEL

    id: str
    test: str
    variant: str
    index: int
    score: Score
    group: Literal["ID", "OOD"] | None
    scenario: Scenario
    prompt: str
    target: CubeColor | None
    cubes: tuple[CubeColor, ...]
    box_label: str
    start: str
    time_limit_s: float
    success_hold_s: float


class Suite(BaseModel):
    """A loaded suite: the spec and every trial expanded and validated, in file order."""

    model_config = _MODEL

    spec: SuiteSpec
    trials: tuple[Trial, ...]
    source: str

    def trial(self, trial_id: str) -> Trial:
        """The trial with that id. Raises ``KeyError``."""
        for trial in self.trials:
            if trial.id == trial_id:
                return trial
        raise KeyError(trial_id)


def _scene(test: TestSpec, variant: VariantSpec, spec: TrialSpec, starts: dict[str, Any]) -> Scenario:
    if len(spec.at) != len(variant.cubes):
        raise ValueError(f"{len(variant.cubes)} cubes ({', '.join(variant.cubes)}) need {len(variant.cubes)} "
                         f"positions, got {len(spec.at)}")  # fmt: skip
    box = variant.box.merged(spec.box)
    centre = box.position()
    if box.zone is not None and math.dist(centre, zone_centre(box.zone)) > ZONE_RADIUS_M:
        raise ValueError(f"the box is outside zone {box.zone}")
    start_name = spec.start or variant.start
    if start_name not in starts:
        raise ValueError(f"unknown start configuration {start_name!r} (the suite has: {', '.join(starts)})")
    cubes = tuple(
        CubeSpec(color=color, position_m=(x, y), yaw_rad=math.radians(yaw_deg))
        for color, (x, y, yaw_deg) in zip(variant.cubes, spec.at, strict=True)
    )
    shape: BoxShape = box.shape or "square"
    if shape not in BOX_GEOMETRY:
        raise ValueError(f"unknown box shape {shape!r}")
    return Scenario(
        cubes=cubes,
        box=BoxSpec(
            color=box.color or "blue",
            shape=shape,
            position_m=centre,
            yaw_rad=math.radians(box.yaw_deg or 0.0),
        ),
        start_joints_rad=starts[start_name],
        grasp_slips=variant.grasp_slips,
        appearance=spec.appearance or Appearance(),
        distractors=tuple(
            DistractorSpec(
                kind=d.kind, color=d.color, position_m=(d.at[0], d.at[1]), yaw_rad=math.radians(d.at[2])
            )
            for d in spec.distractors
        ),
    )


def expand(spec: SuiteSpec, source: str = "") -> Suite:
    """Every trial of ``spec``, validated. Raises :class:`SuiteError` naming the first bad trial."""
    trials: list[Trial] = []
    for test in spec.tests:
        for variant in test.variants:
            if variant.target is not None and variant.target not in variant.cubes:
                raise SuiteError(
                    f"{test.id}/{variant.name}: the target {variant.target} is not among the cubes"
                )
            for i, trial_spec in enumerate(variant.trials, start=1):
                trial_id = f"{test.id}/{variant.name}/{i:02d}"
                try:
                    scenario = _scene(test, variant, trial_spec, dict(spec.starts))
                except ValidationError as exc:
                    reason = "; ".join(e["msg"].removeprefix("Value error, ") for e in exc.errors())
                    raise SuiteError(f"{source or spec.name}: trial {trial_id}: {reason}") from exc
                except ValueError as exc:
                    raise SuiteError(f"{source or spec.name}: trial {trial_id}: {exc}") from exc
                box = variant.box.merged(trial_spec.box)
                trials.append(
                    Trial(
                        id=trial_id,
                        test=test.id,
                        variant=variant.name,
                        index=i,
                        score=test.score,
                        group=test.group,
                        scenario=scenario,
                        prompt=scenario.prompt(variant.target),
                        target=variant.target,
                        cubes=variant.cubes,
                        box_label=box.label(),
                        start=trial_spec.start or variant.start,
                        time_limit_s=variant.time_limit_s or spec.time_limit_s,
                        success_hold_s=spec.success_hold_s,
                    )
                )
    return Suite(spec=spec, trials=tuple(trials), source=source or spec.name)


def suite_path(name_or_file: str) -> Path:
    """A shipped suite's file (``paper``, ``smoke``) or the given path. Raises :class:`SuiteError`."""
    if name_or_file in SHIPPED:
        return Path(str(resources.files("vlacell.tools.evaluation") / "suites" / f"{name_or_file}.yaml"))
    path = Path(name_or_file)
    if not path.is_file():
        raise SuiteError(f"no suite {name_or_file!r}: not one of {', '.join(SHIPPED)} and not a file")
    return path


def load_suite(name_or_file: str) -> Suite:
    """Read and validate a suite (see the module docstring). Raises :class:`SuiteError` with the reason."""
    path = suite_path(name_or_file)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise SuiteError(f"cannot read suite {path}: {exc}") from exc
    try:
        spec = SuiteSpec.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise SuiteError(f"suite {path}: {where}: {first['msg']} ({exc.error_count()} problem(s))") from exc
    return expand(spec, str(path))
