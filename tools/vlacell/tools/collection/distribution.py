"""What demonstrations to collect: a distribution of twin scenes, drawn into a plan of episodes.

A :class:`Distribution` (YAML: ``distributions/reference.yaml`` in this package, or any file of that layout)
says how often each kind of episode occurs and how much every scene varies. :func:`draw_plan` turns it, a seed
and an episode count into an evaluation-suite spec (:class:`~vlacell.tools.evaluation.plan.SuiteSpec`): one
test per kind, one variant and one trial per episode, a start configuration per episode. So the plan is plain
data, validated in full before any cell starts (a scene that could not be built is an error naming it), written
next to the recordings, and run by the same runner as ``vlacell eval``.

The reference distribution mirrors the reference's own dataset: cubes on the 5 x 5 grid (visited evenly:
every 25 episodes cover all 25 cells, in a seeded order), the box in one of several zones for each cube
position, mostly a green cube and the blue square box, some episodes with several cubes of other colours and
the colour in the prompt, a little start-pose jitter, and recovery episodes in which the cube slips out of the
gripper once and the expert picks it again. Visual randomisation (light, table colour, camera position), a turned
box and distractor objects are options, off in the reference distribution and on in ``varied`` (which also
varies the box's colour and shape). Pure: the same (distribution, seed, count) gives the same plan.
"""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path
from typing import Any, Self

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from vlacell.contracts.scenario import (
    BOX_ZONES_M,
    CUBE_COLORS,
    CUBE_GRID,
    DEFAULT_START_JOINTS_RAD,
    MAX_DISTRACTORS,
    MIN_CUBE_SPACING_M,
    BoxColor,
    BoxShape,
    BoxSpec,
    CubeColor,
    CubeSpec,
    grid_point,
    place_distractors,
)
from vlacell.contracts.ur10e import JOINT_RANGES_RAD

_MODEL = ConfigDict(extra="forbid", frozen=True)
#: the distributions shipped with vlacell (``--distribution NAME``)
SHIPPED = ("reference", "varied")


class DistributionError(ValueError):
    """A distribution file is missing, not YAML, or not valid (the message says which and why)."""


class AppearanceRange(BaseModel):
    """Visual randomisation: each episode draws uniformly within these bounds."""

    model_config = _MODEL

    light_scale: tuple[float, float] = (1.0, 1.0)
    table_rgb_jitter: float = Field(default=0.0, ge=0.0, le=0.3)
    camera_shift_m: float = Field(default=0.0, ge=0.0, le=0.05)


def _blue() -> dict[BoxColor, float]:
    return {"blue": 1.0}


def _square() -> dict[BoxShape, float]:
    return {"square": 1.0}


class Distribution(BaseModel):
    """Fractions of episode kinds and the variation of every scene.

    - ``single`` / ``other_colour`` / ``several``: weights of the kinds (normalised): the green cube and the
      blue square box; one cube of another colour (named in the prompt); 2 to ``max_cubes`` cubes, one of them
      named. ``recovery``: the fraction of episodes (of any kind) with one injected grasp slip.
    - ``box_zones``: the zones the box is drawn from (uniformly among those clear of the cubes);
      ``box_jitter_m`` / ``cube_jitter_m``: uniform offsets of the box and of each cube; ``cube_yaw_deg``: cube
      yaw drawn in +-this; ``start_jitter_rad``: per start joint.
    - ``box_colors`` / ``box_shapes``: weights; the reference trained on the blue square box only.
    - ``box_yaw_deg``: the box's yaw drawn in +-this (0: axis-aligned, and no draw is made).
    - ``distractors``: (fewest, most) distractor objects per episode, the count uniform in between (fewer
      when no room is found); (0, 0): none, and no draw is made.
    - ``appearance``: visual randomisation (None: the cell as built).

    Options at 0 draw nothing, so a plan drawn before an option existed is drawn the same today.
    """

    model_config = _MODEL

    name: str = Field(pattern=r"^[A-Za-z0-9_-]{1,32}$")
    single: float = Field(default=0.75, ge=0.0)
    other_colour: float = Field(default=0.1, ge=0.0)
    several: float = Field(default=0.15, ge=0.0)
    max_cubes: int = Field(default=3, ge=2, le=5)
    recovery: float = Field(default=0.1, ge=0.0, le=1.0)
    box_zones: tuple[int, ...] = Field(default=(1, 2, 3, 4, 6, 7, 8, 9), min_length=1)
    box_jitter_m: float = Field(default=0.02, ge=0.0, le=0.05)
    cube_jitter_m: float = Field(default=0.01, ge=0.0, le=0.04)
    cube_yaw_deg: float = Field(default=30.0, ge=0.0, le=45.0)
    start_jitter_rad: float = Field(default=0.05, ge=0.0, le=0.3)
    box_colors: dict[BoxColor, float] = Field(default_factory=_blue, min_length=1)
    box_shapes: dict[BoxShape, float] = Field(default_factory=_square, min_length=1)
    time_limit_s: float = Field(default=40.0, gt=0.0, le=600.0)
    box_yaw_deg: float = Field(default=0.0, ge=0.0, le=90.0)
    distractors: tuple[int, int] = (0, 0)
    appearance: AppearanceRange | None = None

    @model_validator(mode="after")
    def _check(self) -> Self:
        if self.single + self.other_colour + self.several <= 0.0:
            raise ValueError("single + other_colour + several must be positive")
        low, high = self.distractors
        if not 0 <= low <= high <= MAX_DISTRACTORS:
            raise ValueError(
                f"distractors must be (fewest, most) with 0 <= fewest <= most <= {MAX_DISTRACTORS}"
            )
        if bad := [z for z in self.box_zones if z not in BOX_ZONES_M]:
            raise ValueError(f"box zones are 1-9, got {bad}")
        return self


def distribution_path(name_or_file: str) -> Path:
    """A shipped distribution's file or the given path. Raises :class:`DistributionError`."""
    if name_or_file in SHIPPED:
        root = resources.files("vlacell.tools.collection") / "distributions"
        return Path(str(root / f"{name_or_file}.yaml"))
    path = Path(name_or_file)
    if not path.is_file():
        raise DistributionError(
            f"no distribution {name_or_file!r}: not one of {', '.join(SHIPPED)} nor a file"
        )
    return path


def load_distribution(name_or_file: str) -> Distribution:
    """Read and validate a distribution. Raises :class:`DistributionError` with the reason."""
    path = distribution_path(name_or_file)
    try:
        return Distribution.model_validate(yaml.safe_load(path.read_text()))
    except (OSError, yaml.YAMLError) as exc:
        raise DistributionError(f"cannot read {path}: {exc}") from exc
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise DistributionError(f"{path}: {where}: {first['msg']}") from exc


def _weighted(rng: np.random.Generator, weights: dict[Any, float]) -> Any:
    keys = list(weights)
    p = np.array([weights[k] for k in keys], dtype=np.float64)
    return keys[int(rng.choice(len(keys), p=p / p.sum()))]


def _clear_of_box(x: float, y: float, box_xy: tuple[float, float], shape: BoxShape, yaw_rad: float) -> bool:
    box = BoxSpec(color="blue", shape=shape, position_m=box_xy, yaw_rad=yaw_rad)
    return not box.covers(x, y, margin_m=MIN_CUBE_SPACING_M / 2 + 0.01)


def _episode(dist: Distribution, seed: int, k: int, cell: int) -> tuple[str, dict[str, Any], list[float]]:
    """Kind, variant (suite-spec dict) and start joints of episode ``k`` (its grid cell ``cell``)."""
    rng = np.random.default_rng([seed, k])
    kinds = {"single": dist.single, "colour": dist.other_colour, "several": dist.several}
    kind = _weighted(rng, {name: w for name, w in kinds.items() if w > 0})
    color: BoxColor = _weighted(rng, dist.box_colors)
    shape: BoxShape = _weighted(rng, dist.box_shapes)
    n_cubes = int(rng.integers(2, dist.max_cubes + 1)) if kind == "several" else 1
    box_yaw = (
        math.radians(float(rng.uniform(-dist.box_yaw_deg, dist.box_yaw_deg))) if dist.box_yaw_deg else 0.0
    )
    if kind == "single":
        colours: list[CubeColor] = ["green"]
    elif kind == "colour":
        colours = [[c for c in CUBE_COLORS if c != "green"][int(rng.integers(len(CUBE_COLORS) - 1))]]
    else:
        colours = [CUBE_COLORS[i] for i in rng.permutation(len(CUBE_COLORS))[:n_cubes]]
    row, col = divmod(cell, CUBE_GRID)
    gx, gy = grid_point(row, col)
    first = (
        gx + float(rng.uniform(-1, 1)) * dist.cube_jitter_m,
        gy + float(rng.uniform(-1, 1)) * dist.cube_jitter_m,
    )
    zones = [z for z in dist.box_zones if _clear_of_box(*first, BOX_ZONES_M[z], shape, box_yaw)]
    if not zones:
        raise DistributionError(f"episode {k}: no box zone of {list(dist.box_zones)} is clear of the cube")
    zone = zones[int(rng.integers(len(zones)))]
    zx, zy = BOX_ZONES_M[zone]
    box_xy = (
        zx + float(rng.uniform(-1, 1)) * dist.box_jitter_m,
        zy + float(rng.uniform(-1, 1)) * dist.box_jitter_m,
    )
    if not _clear_of_box(*first, box_xy, shape, box_yaw):
        box_xy = (zx, zy)
    yaw = dist.cube_yaw_deg
    positions = [(*first, float(rng.uniform(-yaw, yaw)))]
    for cell2 in rng.permutation(CUBE_GRID * CUBE_GRID):
        if len(positions) == n_cubes:
            break
        x, y = grid_point(*divmod(int(cell2), CUBE_GRID))
        if all(math.dist((x, y), p[:2]) >= MIN_CUBE_SPACING_M + 0.02 for p in positions) and _clear_of_box(
            x, y, box_xy, shape, box_yaw
        ):
            positions.append((x, y, float(rng.uniform(-yaw, yaw))))
    if len(positions) < n_cubes:
        colours = colours[: len(positions)]
    target = colours[int(rng.integers(len(colours)))] if kind == "several" else colours[0]
    trial: dict[str, Any] = {"at": [list(p) for p in positions], "start": f"e{k:05d}"}
    if dist.appearance is not None:
        look = dist.appearance
        base = np.array([0.78, 0.77, 0.74])
        table = np.clip(base + rng.uniform(-1, 1, 3) * look.table_rgb_jitter, 0.0, 1.0)
        trial["appearance"] = {
            "light_scale": float(rng.uniform(*look.light_scale)),
            "table_rgb": [float(c) for c in table],
            "camera_shift_m": [float(c) for c in rng.uniform(-1, 1, 3) * look.camera_shift_m],
        }
    slips = 1 if rng.random() < dist.recovery else 0
    box: dict[str, Any] = {"at": list(box_xy), "color": color, "shape": shape}
    if box_yaw:
        box["yaw_deg"] = math.degrees(box_yaw)
    variant = {
        "name": f"{k:05d}",
        "box": box,
        "cubes": colours,
        "target": target,
        "start": f"e{k:05d}",
        "grasp_slips": slips,
        "time_limit_s": dist.time_limit_s * (1.5 if slips else 1.0),
        "trials": [trial],
    }
    jitter = rng.uniform(-dist.start_jitter_rad, dist.start_jitter_rad, 6)
    start = [
        float(np.clip(q + j, lo, hi))
        for q, j, (lo, hi) in zip(DEFAULT_START_JOINTS_RAD, jitter, JOINT_RANGES_RAD, strict=True)
    ]
    if dist.distractors[1] > 0:
        count = int(rng.integers(dist.distractors[0], dist.distractors[1] + 1))
        cubes = [
            CubeSpec(color=c, position_m=(x, y)) for c, (x, y, _) in zip(colours, positions, strict=False)
        ]
        spec = BoxSpec(color=color, shape=shape, position_m=box_xy, yaw_rad=box_yaw)
        trial["distractors"] = [
            {"kind": d.kind, "color": d.color, "at": [*d.position_m, math.degrees(d.yaw_rad)]}
            for d in place_distractors(rng, count, cubes, spec)
        ]
    return ("recovery" if slips else kind), variant, start


def draw_plan(dist: Distribution, episodes: int, seed: int) -> dict[str, Any]:
    """The suite-spec dict of ``episodes`` demonstrations drawn from ``dist`` with ``seed`` (deterministic).
    Tests: ``single``, ``colour``, ``several``, ``recovery`` (those that occur), in that order; trial ids
    ``<kind>/<episode number>/01``. Raises :class:`DistributionError` when a scene cannot be drawn."""
    if episodes < 1:
        raise DistributionError(f"--episodes must be at least 1, got {episodes}")
    order = np.random.default_rng([seed, 2**31]).permutation(CUBE_GRID * CUBE_GRID)
    starts: dict[str, list[float]] = {}
    tests: dict[str, list[dict[str, Any]]] = {"single": [], "colour": [], "several": [], "recovery": []}
    for k in range(episodes):
        kind, variant, start = _episode(dist, seed, k, int(order[k % len(order)]))
        starts[variant["start"]] = start
        tests[kind].append(variant)
    titles = {"single": "green cube, named box", "colour": "one cube of another colour, named",
              "several": "several cubes, one named", "recovery": "one injected grasp slip, picked again"}  # fmt: skip
    return {
        "name": f"collect-{dist.name}"[:32],
        "title": f"{episodes} demonstrations drawn from the {dist.name!r} distribution, seed {seed}",
        "time_limit_s": dist.time_limit_s,
        "success_hold_s": 0.5,
        "starts": starts,
        "tests": [
            {"id": kind, "title": titles[kind], "score": "pick_place", "variants": variants}
            for kind, variants in tests.items()
            if variants
        ],
    }
