"""What the twin shows at reset: which cubes lie where, which box stands where, and the arm's start pose.

Frame and units: the robot base frame (x forward, y left, z up; metres, radians). The table top is the plane
z = 0; cube and box positions are (x, y) on it. Every model here is a frozen pydantic model, so a scenario
can be logged, stored with an episode and replayed exactly. Plain data: thread-safe.

Layout (it follows the reference cell, which used a 5 x 5 grid of cube positions and 9 box zones):

- cubes are sampled on a 5 x 5 grid over :data:`CUBE_AREA_M` with a little jitter and any yaw;
- the box is sampled in one of 9 zones (3 x 3 over :data:`BOX_ZONE_CENTRES_M`) with a little jitter, turned
  about z by ``yaw_rad`` (0 unless asked for);
- up to :data:`MAX_DISTRACTORS` distractor objects (a can, a puck, a bar; colours no cube or box has) may stand
  on the table, clear of the cubes by :data:`DISTRACTOR_CLEARANCE_M` and of the box;
- the start pose is :data:`DEFAULT_START_JOINTS_RAD` (gripper 0.35 m above the table, pointing down).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, Self, get_args

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from vlacell.contracts.ur10e import JOINT_RANGES_RAD

CubeColor = Literal["green", "yellow", "blue", "gray", "orange"]
BoxColor = Literal["blue", "black", "orange"]
BoxShape = Literal["square", "round", "cardboard"]
DistractorKind = Literal["can", "puck", "bar"]
DistractorColor = Literal["red", "white", "purple"]

CUBE_COLORS: tuple[CubeColor, ...] = get_args(CubeColor)
BOX_COLORS: tuple[BoxColor, ...] = get_args(BoxColor)
BOX_SHAPES: tuple[BoxShape, ...] = get_args(BoxShape)
DISTRACTOR_KINDS: tuple[DistractorKind, ...] = get_args(DistractorKind)
DISTRACTOR_COLORS: tuple[DistractorColor, ...] = get_args(DistractorColor)

#: edge length of every cube (m)
CUBE_SIZE_M = 0.04
#: extent of the table top in the base frame: (min, max) in x and in y (m)
TABLE_X_M = (-0.35, 1.25)
TABLE_Y_M = (-0.80, 0.80)
#: reachable ring for objects: horizontal distance from the base z axis (m)
REACH_M = (0.35, 1.0)
#: cube centres closer than this overlap (a cube's diagonal plus 3 mm, so any yaws are safe)
MIN_CUBE_SPACING_M = CUBE_SIZE_M * math.sqrt(2.0) + 0.003
#: area of the 5 x 5 cube grid: (x min, x max), (y min, y max)
CUBE_AREA_M = ((0.40, 0.80), (-0.30, 0.30))
CUBE_GRID = 5
#: centres of the 9 box zones are the product of these x and y values (m)
BOX_ZONE_CENTRES_M = ((0.42, 0.62, 0.82), (-0.38, 0.0, 0.38))
#: the box zones, numbered 1-9 row by row from the robot outwards (x 0.42, 0.62, 0.82 m) and, in each row, from
#: the robot's left to its right (y +0.38, 0, -0.38 m): zone 5 is the middle of the workspace
BOX_ZONES_M: dict[int, tuple[float, float]] = {
    3 * row + col + 1: (BOX_ZONE_CENTRES_M[0][row], BOX_ZONE_CENTRES_M[1][2 - col])
    for row in range(3)
    for col in range(3)
}


def zone_centre(*zones: int) -> tuple[float, float]:
    """The centre of a box zone, or the midpoint between zones (``zone_centre(5, 4)``: "between 5 and 4").

    Raises ``ValueError`` for a zone outside 1-9."""
    if not zones or any(z not in BOX_ZONES_M for z in zones):
        raise ValueError(f"box zones are numbered 1-9, got {zones}")
    xs, ys = zip(*(BOX_ZONES_M[z] for z in zones), strict=True)
    return (sum(xs) / len(xs), sum(ys) / len(ys))


def grid_point(row: int, col: int) -> tuple[float, float]:
    """The (x, y) of cell (row, col) of the 5 x 5 cube grid (row 0 nearest the robot, col 0 on its left).

    Raises ``ValueError`` outside 0-4."""
    if not (0 <= row < CUBE_GRID and 0 <= col < CUBE_GRID):
        raise ValueError(f"the cube grid has rows and columns 0-{CUBE_GRID - 1}, got ({row}, {col})")
    (x0, x1), (y0, y1) = CUBE_AREA_M
    step_x, step_y = (x1 - x0) / (CUBE_GRID - 1), (y1 - y0) / (CUBE_GRID - 1)
    return (x0 + row * step_x, y1 - col * step_y)


#: TCP at (0.55, 0, 0.35) m, gripper pointing straight down, fingers closing along the base y axis
DEFAULT_START_JOINTS_RAD = (2.81941, -1.81068, 2.10227, -1.86238, -1.5708, 1.24862)


@dataclass(frozen=True)
class BoxGeometry:
    """Size of one box shape (m). Boxes stand axis-aligned; ``round`` boxes have a circular footprint of radius
    ``half_outer_m[0]``. ``height_m`` is the wall top above the table, ``wall_m`` the wall thickness."""

    half_outer_m: tuple[float, float]
    wall_m: float
    height_m: float
    round: bool = False

    @property
    def half_inner_m(self) -> tuple[float, float]:
        """Half extents (or radius, twice) of the inside of the box (m)."""
        return (self.half_outer_m[0] - self.wall_m, self.half_outer_m[1] - self.wall_m)

    def covers(self, dx: float, dy: float, margin_m: float = 0.0) -> bool:
        """Whether the point (dx, dy) from the box centre lies on the footprint grown by ``margin_m``."""
        if self.round:
            return math.hypot(dx, dy) < self.half_outer_m[0] + margin_m
        return abs(dx) < self.half_outer_m[0] + margin_m and abs(dy) < self.half_outer_m[1] + margin_m

    def inside(self, dx: float, dy: float, margin_m: float = 0.0) -> bool:
        """Whether (dx, dy) from the centre lies inside the walls, at least ``margin_m`` from them."""
        hx, hy = self.half_inner_m
        if self.round:
            return math.hypot(dx, dy) < hx - margin_m
        return abs(dx) < hx - margin_m and abs(dy) < hy - margin_m


BOX_GEOMETRY: dict[BoxShape, BoxGeometry] = {
    "square": BoxGeometry(half_outer_m=(0.085, 0.085), wall_m=0.008, height_m=0.06),
    "round": BoxGeometry(half_outer_m=(0.09, 0.09), wall_m=0.008, height_m=0.06, round=True),
    "cardboard": BoxGeometry(half_outer_m=(0.11, 0.08), wall_m=0.006, height_m=0.07),
}

_MODEL = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


def _check_on_table(what: str, x: float, y: float, half_x: float = 0.0, half_y: float = 0.0) -> None:
    (x0, x1), (y0, y1) = TABLE_X_M, TABLE_Y_M
    if not (x0 + half_x <= x <= x1 - half_x and y0 + half_y <= y <= y1 - half_y):
        raise ValueError(
            f"{what} at ({x:.3f}, {y:.3f}) m is off the table: its centre must be within "
            f"x [{x0 + half_x:.3f}, {x1 - half_x:.3f}], y [{y0 + half_y:.3f}, {y1 - half_y:.3f}] m"
        )
    radius = math.hypot(x, y)
    if not REACH_M[0] <= radius <= REACH_M[1]:
        raise ValueError(
            f"{what} at ({x:.3f}, {y:.3f}) m is out of reach: its distance from the base axis is {radius:.3f} m,"
            f" allowed [{REACH_M[0]:.2f}, {REACH_M[1]:.2f}] m"
        )


class CubeSpec(BaseModel):
    """One 4 cm cube lying flat on the table: ``position_m`` (x, y) of its centre, ``yaw_rad`` about z."""

    model_config = _MODEL

    color: CubeColor
    position_m: tuple[float, float]
    yaw_rad: float = 0.0

    @model_validator(mode="after")
    def _check(self) -> Self:
        half = CUBE_SIZE_M / 2
        _check_on_table(f"cube {self.color}", *self.position_m, half, half)
        return self


def _yawed_half_extent(half_x: float, half_y: float, yaw_rad: float) -> tuple[float, float]:
    """Half extents (x, y) of the axis-aligned bounds of a ``2 half_x`` x ``2 half_y`` rectangle turned by yaw."""
    c, s = abs(math.cos(yaw_rad)), abs(math.sin(yaw_rad))
    return (c * half_x + s * half_y, s * half_x + c * half_y)


class BoxSpec(BaseModel):
    """The target box: its ``color``, ``shape``, the (x, y) of its centre and ``yaw_rad``, its turn about z
    (-pi..pi; 0 = the walls parallel to the base axes, the long side of the cardboard box along x).

    The cardboard box always looks like cardboard (its ``color`` is recorded but not shown)."""

    model_config = _MODEL

    color: BoxColor
    shape: BoxShape
    position_m: tuple[float, float]
    yaw_rad: float = Field(default=0.0, ge=-math.pi, le=math.pi)

    @property
    def geometry(self) -> BoxGeometry:
        """The size of this box's shape."""
        return BOX_GEOMETRY[self.shape]

    def local(self, x: float, y: float) -> tuple[float, float]:
        """The table point (x, y) (base frame, m) in the box's own frame: from its centre, along its walls."""
        dx, dy = x - self.position_m[0], y - self.position_m[1]
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return (c * dx + s * dy, -s * dx + c * dy)

    def covers(self, x: float, y: float, margin_m: float = 0.0) -> bool:
        """Whether the table point (x, y) (m) lies on the box's footprint grown by ``margin_m``."""
        return self.geometry.covers(*self.local(x, y), margin_m=margin_m)

    def holds(self, x: float, y: float, margin_m: float = 0.0) -> bool:
        """Whether the table point (x, y) (m) lies inside the box's walls, at least ``margin_m`` from them."""
        return self.geometry.inside(*self.local(x, y), margin_m=margin_m)

    @property
    def name(self) -> str:
        """What a prompt calls this box: its colour, or "cardboard" for the cardboard box (which shows no colour)."""
        return "cardboard" if self.shape == "cardboard" else self.color

    @model_validator(mode="after")
    def _check(self) -> Self:
        hx, hy = self.geometry.half_outer_m
        if not self.geometry.round:
            hx, hy = _yawed_half_extent(hx, hy, self.yaw_rad)
        _check_on_table(f"{self.color} {self.shape} box", *self.position_m, hx, hy)
        return self


@dataclass(frozen=True)
class DistractorGeometry:
    """Size of one distractor kind (m): a cylinder of ``radius_m`` (``half_y_m`` unused) or a box of half
    extents ``radius_m`` x ``half_y_m`` in x and y, both ``height_m`` tall, and its mass (kg)."""

    radius_m: float
    half_y_m: float
    height_m: float
    mass_kg: float
    cylinder: bool

    @property
    def footprint_radius_m(self) -> float:
        """The radius of the smallest circle about its centre that covers its footprint, at any yaw."""
        return self.radius_m if self.cylinder else math.hypot(self.radius_m, self.half_y_m)


DISTRACTOR_GEOMETRY: dict[DistractorKind, DistractorGeometry] = {
    "can": DistractorGeometry(radius_m=0.03, half_y_m=0.03, height_m=0.08, mass_kg=0.15, cylinder=True),
    "puck": DistractorGeometry(radius_m=0.04, half_y_m=0.04, height_m=0.024, mass_kg=0.1, cylinder=True),
    "bar": DistractorGeometry(radius_m=0.07, half_y_m=0.02, height_m=0.04, mass_kg=0.1, cylinder=False),
}
#: the most distractors one scene may hold; the twin has this many bodies of each kind
MAX_DISTRACTORS = 3
#: a distractor's footprint keeps at least this far from every cube's centre (m): the open fingers reach 4 cm
#: either side of the TCP and the hand's housing 4.5 cm, so a grasp from straight above never touches one
DISTRACTOR_CLEARANCE_M = 0.065
#: ... and this far from the box's footprint and from each other (m)
DISTRACTOR_GAP_M = 0.02


class DistractorSpec(BaseModel):
    """One object that is not part of the task, standing on the table: its ``kind`` (a can, a puck, a bar),
    ``color``, the (x, y) of its centre (m) and ``yaw_rad`` about z."""

    model_config = _MODEL

    kind: DistractorKind
    color: DistractorColor
    position_m: tuple[float, float]
    yaw_rad: float = 0.0

    @property
    def geometry(self) -> DistractorGeometry:
        """The size of this kind."""
        return DISTRACTOR_GEOMETRY[self.kind]

    @model_validator(mode="after")
    def _check(self) -> Self:
        r = self.geometry.footprint_radius_m
        _check_on_table(f"{self.color} {self.kind}", *self.position_m, r, r)
        return self


def distractor_conflict(
    spec: DistractorSpec, cubes: Sequence[CubeSpec], box: BoxSpec, others: Sequence[DistractorSpec]
) -> str | None:
    """Why ``spec`` cannot stand there (too near a cube, on the box, on another distractor), or None."""
    r = spec.geometry.footprint_radius_m
    for cube in cubes:
        gap = math.dist(spec.position_m, cube.position_m) - r
        if gap < DISTRACTOR_CLEARANCE_M:
            return (
                f"the {spec.color} {spec.kind} at ({spec.position_m[0]:.3f}, {spec.position_m[1]:.3f}) m is "
                f"{gap:.3f} m from the {cube.color} cube's centre, need {DISTRACTOR_CLEARANCE_M:.3f} m"
            )
    if box.covers(*spec.position_m, margin_m=r + DISTRACTOR_GAP_M):
        return f"the {spec.color} {spec.kind} at ({spec.position_m[0]:.3f}, {spec.position_m[1]:.3f}) m is on the box"
    for other in others:
        gap = math.dist(spec.position_m, other.position_m) - r - other.geometry.footprint_radius_m
        if gap < DISTRACTOR_GAP_M:
            return f"the {spec.color} {spec.kind} and the {other.color} {other.kind} overlap"
    return None


def place_distractors(
    rng: np.random.Generator, count: int, cubes: Sequence[CubeSpec], box: BoxSpec, tries: int = 200
) -> tuple[DistractorSpec, ...]:
    """Up to ``count`` (at most :data:`MAX_DISTRACTORS`) distractors drawn with ``rng``: kind and colour
    uniform, position uniform over the cube area grown by 5 cm, any yaw, rejected while they conflict
    (:func:`distractor_conflict`). Fewer come back when ``tries`` draws do not find room. Deterministic in
    ``rng``."""
    (x0, x1), (y0, y1) = CUBE_AREA_M
    placed: list[DistractorSpec] = []
    for _ in range(tries):
        if len(placed) >= min(count, MAX_DISTRACTORS):
            break
        kind = DISTRACTOR_KINDS[int(rng.integers(len(DISTRACTOR_KINDS)))]
        color = DISTRACTOR_COLORS[int(rng.integers(len(DISTRACTOR_COLORS)))]
        x, y = float(rng.uniform(x0 - 0.05, x1 + 0.05)), float(rng.uniform(y0 - 0.05, y1 + 0.05))
        yaw = float(rng.uniform(-math.pi, math.pi))
        try:
            spec = DistractorSpec(kind=kind, color=color, position_m=(x, y), yaw_rad=yaw)
        except ValueError:
            continue
        if distractor_conflict(spec, cubes, box, placed) is None:
            placed.append(spec)
    return tuple(placed)


#: the most injected grasp slips a scenario may ask for
MAX_GRASP_SLIPS = 3


class Appearance(BaseModel):
    """How the cell looks (visual randomisation; the default is the cell as built).

    - ``light_scale``: the ceiling light's brightness, times the default (0.3-2.0);
    - ``table_rgb``: the table top's colour (each channel 0-1), None = the default light grey;
    - ``camera_shift_m``: (x, y, z) added to the positions of the static cameras (top, side), at most 5 cm per
      axis; the wrist camera rides on the arm and is not moved.
    """

    model_config = _MODEL

    light_scale: float = Field(default=1.0, ge=0.3, le=2.0)
    table_rgb: tuple[float, float, float] | None = None
    camera_shift_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @model_validator(mode="after")
    def _check(self) -> Self:
        if self.table_rgb is not None and not all(0.0 <= c <= 1.0 for c in self.table_rgb):
            raise ValueError(f"table_rgb channels must be in [0, 1], got {self.table_rgb}")
        if any(abs(c) > 0.05 for c in self.camera_shift_m):
            raise ValueError(f"camera_shift_m must be within 0.05 m per axis, got {self.camera_shift_m}")
        return self


class Scenario(BaseModel):
    """A whole reset: 1 to 5 cubes of distinct colours, one box, the arm's start joints (rad, UR order:
    shoulder pan, shoulder lift, elbow, wrist 1, 2, 3) and the seed it was drawn from (None if hand-made).

    ``grasp_slips``: the twin's grip holds far more than a cube weighs, so a cube never drops by itself; this
    many times in the episode, a cube lifted 5 cm clear of the table slips out of the fingers (their friction
    vanishes for a moment), so demonstrations include recoveries. ``appearance``: the visual randomisation.
    ``distractors``: objects that are not part of the task (at most :data:`MAX_DISTRACTORS`, clear of the
    cubes and the box)."""

    model_config = _MODEL

    cubes: tuple[CubeSpec, ...] = Field(min_length=1, max_length=5)
    box: BoxSpec
    start_joints_rad: tuple[float, float, float, float, float, float] = DEFAULT_START_JOINTS_RAD
    seed: int | None = None
    grasp_slips: int = Field(default=0, ge=0, le=MAX_GRASP_SLIPS)
    appearance: Appearance = Appearance()
    distractors: tuple[DistractorSpec, ...] = Field(default=(), max_length=MAX_DISTRACTORS)

    @model_validator(mode="after")
    def _check(self) -> Self:
        colors = [c.color for c in self.cubes]
        duplicates = sorted({c for c in colors if colors.count(c) > 1})
        if duplicates:
            raise ValueError(f"cube colours must be unique, repeated: {', '.join(duplicates)}")
        for i, (q, (lo, hi)) in enumerate(zip(self.start_joints_rad, JOINT_RANGES_RAD, strict=True)):
            if not lo <= q <= hi:
                raise ValueError(
                    f"start_joints_rad[{i}] = {q:.4f} rad is outside the joint range [{lo:.4f}, {hi:.4f}]"
                )
        for i, a in enumerate(self.cubes):
            for b in self.cubes[i + 1 :]:
                gap = math.dist(a.position_m, b.position_m)
                if gap < MIN_CUBE_SPACING_M:
                    raise ValueError(
                        f"cubes {a.color} and {b.color} overlap: centres {gap:.3f} m apart, "
                        f"need at least {MIN_CUBE_SPACING_M:.3f} m"
                    )
        bx, by = self.box.position_m
        for cube in self.cubes:
            if self.box.covers(*cube.position_m, margin_m=MIN_CUBE_SPACING_M / 2):
                raise ValueError(
                    f"cube {cube.color} at ({cube.position_m[0]:.3f}, {cube.position_m[1]:.3f}) m overlaps "
                    f"the {self.box.shape} box at ({bx:.3f}, {by:.3f}) m"
                )
        for i, distractor in enumerate(self.distractors):
            if (
                why := distractor_conflict(distractor, self.cubes, self.box, self.distractors[:i])
            ) is not None:
                raise ValueError(why)
        return self

    def prompt(self, cube_color: str | None = "first") -> str:
        """The reference task prompt for this scene: "Pick up the [colour] cube and put it in the [box] box."

        ``cube_color``: the cube to name; ``"first"`` = the scenario's first cube; ``None`` = name no colour (the
        reference's T6). The box is named as it looks (:attr:`BoxSpec.name`)."""
        color = self.cubes[0].color if cube_color == "first" else cube_color
        cube = f"{color} cube" if color else "cube"
        return f"Pick up the {cube} and put it in the {self.box.name} box."

    def cube(self, color: CubeColor) -> CubeSpec:
        """The cube of that colour. Raises ``KeyError`` if the scenario has none."""
        for cube in self.cubes:
            if cube.color == color:
                return cube
        raise KeyError(f"the scenario has no {color} cube (it has: {', '.join(c.color for c in self.cubes)})")

    @classmethod
    def default(cls) -> Scenario:
        """The reference task: one green cube in the middle of the grid, the blue square box to its left."""
        return cls(
            cubes=(CubeSpec(color="green", position_m=(0.60, 0.0)),),
            box=BoxSpec(color="blue", shape="square", position_m=(0.62, 0.38)),
        )

    @classmethod
    def random(
        cls,
        seed: int,
        *,
        n_cubes: int = 1,
        cube_colors: Sequence[CubeColor] | None = None,
        box_color: BoxColor | None = None,
        box_shape: BoxShape | None = None,
        start_jitter_rad: float = 0.1,
        box_yaw_rad: float = 0.0,
        n_distractors: int = 0,
    ) -> Scenario:
        """A scenario drawn from ``seed`` alone (``numpy.random.default_rng(seed)``): same seed, same scenario.

        - ``cube_colors``: the colours to draw ``n_cubes`` distinct ones from (all five by default); give
          exactly ``n_cubes`` colours to get those, in that order.
        - ``box_color`` / ``box_shape``: fixed if given, else drawn.
        - ``start_jitter_rad``: each start joint is the default plus a uniform draw in +-this.
        - ``box_yaw_rad``: the box's yaw is drawn in +-this (0: axis-aligned, and no draw is made, so a seed's
          scene is the one it was before yaw existed).
        - ``n_distractors``: that many distractors (:func:`place_distractors`; fewer if no room), drawn last.

        Raises ``ValueError`` for ``n_cubes`` outside 1..5 or too few colours.
        """
        if not 1 <= n_cubes <= 5:
            raise ValueError(f"n_cubes must be in 1..5, got {n_cubes}")
        pool = list(dict.fromkeys(cube_colors if cube_colors is not None else CUBE_COLORS))
        if len(pool) < n_cubes:
            raise ValueError(f"{n_cubes} cubes need {n_cubes} distinct colours, got {pool}")
        rng = np.random.default_rng(seed)
        colors = pool if len(pool) == n_cubes else [pool[i] for i in rng.permutation(len(pool))[:n_cubes]]
        shape: BoxShape = (
            box_shape if box_shape is not None else BOX_SHAPES[int(rng.integers(len(BOX_SHAPES)))]
        )
        color: BoxColor = (
            box_color if box_color is not None else BOX_COLORS[int(rng.integers(len(BOX_COLORS)))]
        )
        xs, ys = BOX_ZONE_CENTRES_M
        zone = int(rng.integers(9))
        jitter = rng.uniform(-0.03, 0.03, size=2)
        box_yaw = float(rng.uniform(-box_yaw_rad, box_yaw_rad)) if box_yaw_rad > 0.0 else 0.0
        box = BoxSpec(
            color=color,
            shape=shape,
            position_m=(xs[zone // 3] + float(jitter[0]), ys[zone % 3] + float(jitter[1])),
            yaw_rad=box_yaw,
        )
        (x0, x1), (y0, y1) = CUBE_AREA_M
        grid_x = np.linspace(x0, x1, CUBE_GRID)
        grid_y = np.linspace(y0, y1, CUBE_GRID)
        cubes: list[CubeSpec] = []
        for cell in rng.permutation(CUBE_GRID * CUBE_GRID):
            if len(cubes) == n_cubes:
                break
            offset = rng.uniform(-0.015, 0.015, size=2)
            x = float(grid_x[cell // CUBE_GRID] + offset[0])
            y = float(grid_y[cell % CUBE_GRID] + offset[1])
            if box.covers(x, y, margin_m=MIN_CUBE_SPACING_M / 2 + 0.01):
                continue
            yaw = float(rng.uniform(-math.pi / 4, math.pi / 4))
            cubes.append(CubeSpec(color=colors[len(cubes)], position_m=(x, y), yaw_rad=yaw))
        jitter_q = rng.uniform(-start_jitter_rad, start_jitter_rad, size=6)
        start = tuple(
            float(np.clip(q + j, lo, hi))
            for q, j, (lo, hi) in zip(DEFAULT_START_JOINTS_RAD, jitter_q, JOINT_RANGES_RAD, strict=True)
        )
        distractors = place_distractors(rng, n_distractors, cubes, box) if n_distractors > 0 else ()
        return cls(cubes=tuple(cubes), box=box, start_joints_rad=start, seed=seed, distractors=distractors)


#: bound on the start-pose jitter a random draw may ask for (rad per joint)
MAX_START_JITTER_RAD = 0.5


class RandomScenario(BaseModel):
    """A scenario to draw from a seed (:meth:`Scenario.random`): same request, same scene.

    ``cube_colors`` (1-5 distinct colours) restricts the cube colours drawn; ``box_color`` / ``box_shape`` fix
    the box; ``start_jitter_rad`` is the uniform jitter of each start joint, at most
    :data:`MAX_START_JITTER_RAD`; ``box_yaw_rad`` bounds the box's drawn yaw; ``n_distractors`` distractors
    are added."""

    model_config = _MODEL

    seed: int = Field(ge=0, lt=2**63)
    n_cubes: int = Field(default=1, ge=1, le=5)
    cube_colors: tuple[CubeColor, ...] | None = Field(default=None, min_length=1, max_length=5)
    box_color: BoxColor | None = None
    box_shape: BoxShape | None = None
    start_jitter_rad: float = Field(default=0.1, ge=0.0, le=MAX_START_JITTER_RAD)
    box_yaw_rad: float = Field(default=0.0, ge=0.0, le=math.pi)
    n_distractors: int = Field(default=0, ge=0, le=MAX_DISTRACTORS)

    @model_validator(mode="after")
    def _check(self) -> Self:
        if self.cube_colors is not None:
            if len(set(self.cube_colors)) != len(self.cube_colors):
                raise ValueError(f"cube_colors must be distinct, got {list(self.cube_colors)}")
            if len(self.cube_colors) < self.n_cubes:
                raise ValueError(
                    f"{self.n_cubes} cubes need {self.n_cubes} distinct colours, got {list(self.cube_colors)}"
                )
        return self

    def draw(self) -> Scenario:
        """The scenario this request names (deterministic)."""
        return Scenario.random(
            self.seed,
            n_cubes=self.n_cubes,
            cube_colors=self.cube_colors,
            box_color=self.box_color,
            box_shape=self.box_shape,
            start_jitter_rad=self.start_jitter_rad,
            box_yaw_rad=self.box_yaw_rad,
            n_distractors=self.n_distractors,
        )


class ScenarioRequest(BaseModel):
    """What the twin resets its scene to: an explicit ``scenario``, a ``random`` draw, or neither (the robot's
    configured scenario). Validated in full wherever it is parsed (recorder, robot, tools): a scene that could
    not be built never reaches the twin."""

    model_config = _MODEL

    scenario: Scenario | None = None
    random: RandomScenario | None = None

    @model_validator(mode="after")
    def _check(self) -> Self:
        if self.scenario is not None and self.random is not None:
            raise ValueError("give either scenario or random, not both")
        return self

    def resolve(self) -> Scenario | None:
        """The scene asked for; ``None`` = the robot's configured scenario."""
        return self.random.draw() if self.random is not None else self.scenario
