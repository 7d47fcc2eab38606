"""Scenario contract: a turned box (its footprint, inside and on-table checks in its own frame) and distractor
objects (clearances, limits, seeded draws that leave every earlier seed's scene as it was)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from vlacell.contracts.scenario import (
    DISTRACTOR_CLEARANCE_M,
    DISTRACTOR_GEOMETRY,
    BoxSpec,
    CubeSpec,
    DistractorSpec,
    RandomScenario,
    Scenario,
    place_distractors,
)

QUARTER = math.pi / 2


@pytest.mark.parametrize(
    ("yaw_rad", "point_m", "covers", "holds"),
    [
        # the cardboard box is 0.22 m long in x and 0.16 m in y when axis-aligned (walls 6 mm)
        (0.0, (0.60 + 0.10, 0.0), True, True),
        (0.0, (0.60, 0.0 + 0.10), False, False),
        (QUARTER, (0.60 + 0.10, 0.0), False, False),  # turned a quarter: long in y now
        (QUARTER, (0.60, 0.0 + 0.10), True, True),
        (math.pi / 4, (0.675, 0.075), True, False),  # along the long axis 0.106 m out: on the wall
        (math.pi / 4, (0.60 + 0.05, 0.0 - 0.05), True, True),  # across, 0.071 m out: inside (0.074)
        (math.pi / 4, (0.60 + 0.06, 0.0 - 0.06), False, False),  # across, 0.085 m out: beyond the wall
    ],
    ids=["0-long", "0-short", "90-long", "90-short", "45-long-wall", "45-short-in", "45-short-out"],
)
def test_a_turned_box_covers_and_holds_in_its_own_frame(
    yaw_rad: float, point_m: tuple[float, float], covers: bool, holds: bool
) -> None:
    box = BoxSpec(color="blue", shape="cardboard", position_m=(0.60, 0.0), yaw_rad=yaw_rad)
    assert box.covers(*point_m) is covers
    assert box.holds(*point_m) is holds


def test_the_on_table_check_uses_the_turned_footprint() -> None:
    # 0.71 + 0.08 = 0.79 <= 0.80 m axis-aligned; turned a quarter its half extent in y is 0.11: off the table
    BoxSpec(color="blue", shape="cardboard", position_m=(0.50, 0.71))
    with pytest.raises(ValidationError, match="off the table"):
        BoxSpec(color="blue", shape="cardboard", position_m=(0.50, 0.71), yaw_rad=QUARTER)
    # the round box has no turn to speak of
    BoxSpec(color="blue", shape="round", position_m=(0.50, 0.70), yaw_rad=1.0)
    with pytest.raises(ValidationError, match=r"less than or equal to 3\.14"):
        BoxSpec(color="blue", shape="square", position_m=(0.50, 0.0), yaw_rad=4.0)


def _scene(*distractors: DistractorSpec) -> Scenario:
    return Scenario(
        cubes=(CubeSpec(color="green", position_m=(0.60, 0.0)),),
        box=BoxSpec(color="blue", shape="square", position_m=(0.62, 0.38)),
        distractors=distractors,
    )


@pytest.mark.parametrize(
    ("distractors", "message"),
    [
        # a can (radius 3 cm) 9 cm from the cube: its edge is 6 cm away, need 6.5 cm
        ([("can", "red", (0.69, 0.0))], "0.060 m from the green cube's centre, need 0.065 m"),
        ([("puck", "white", (0.62, 0.30))], "is on the box"),
        (
            [("can", "red", (0.45, -0.30)), ("can", "white", (0.45, -0.24))],
            "the white can and the red can overlap",
        ),
        ([("bar", "red", (1.2, 0.0))], "off the table"),
        ([("can", "red", (0.45, -0.30))] * 4, "at most 3"),
    ],
    ids=["near-cube", "on-box", "overlapping", "off-table", "too-many"],
)
def test_distractors_that_would_get_in_the_way_are_refused(
    distractors: list[tuple[str, str, tuple[float, float]]], message: str
) -> None:
    with pytest.raises(ValidationError, match=message):
        _scene(*(DistractorSpec(kind=k, color=c, position_m=p) for k, c, p in distractors))


def test_distractors_clear_of_everything_are_accepted() -> None:
    # positive control for the refusals: the same can 10 cm from the cube (7 cm edge) is fine
    scene = _scene(
        DistractorSpec(kind="can", color="red", position_m=(0.70, 0.0)),
        DistractorSpec(kind="bar", color="purple", position_m=(0.45, -0.30), yaw_rad=1.0),
    )
    assert [d.kind for d in scene.distractors] == ["can", "bar"]


def test_placed_distractors_are_clear_deterministic_and_bounded() -> None:
    cubes = (CubeSpec(color="green", position_m=(0.60, 0.0)), CubeSpec(color="blue", position_m=(0.45, 0.2)))
    box = BoxSpec(color="blue", shape="square", position_m=(0.62, -0.38), yaw_rad=0.3)
    first = place_distractors(np.random.default_rng(5), 3, cubes, box)
    assert first == place_distractors(np.random.default_rng(5), 3, cubes, box)
    assert len(first) == 3
    assert len(place_distractors(np.random.default_rng(5), 9, cubes, box)) == 3, (
        "never more than the twin has"
    )
    for d in first:
        for cube in cubes:
            assert (
                math.dist(d.position_m, cube.position_m) - d.geometry.footprint_radius_m
                >= DISTRACTOR_CLEARANCE_M
            )
    Scenario(cubes=cubes, box=box, distractors=first)  # the scene validates


def test_random_draws_are_unchanged_by_the_new_options_left_at_zero() -> None:
    """Pinned before box yaw and distractors existed: seed 11 with three cubes."""
    s = Scenario.random(11, n_cubes=3)
    assert [(c.color, c.position_m) for c in s.cubes] == [
        ("yellow", (0.40274785911847133, 0.2920590369500274)),
        ("orange", (0.8110200065552725, 0.2888627901368355)),
        ("blue", (0.711878329247511, 0.29789846076143506)),
    ]
    assert (s.box.shape, s.box.color, s.box.position_m) == (
        "round",
        "orange",
        (0.39887556507464733, -0.35430733862237784),
    )
    assert s.box.yaw_rad == 0.0 and s.distractors == ()


def test_random_draws_turn_the_box_and_add_distractors_when_asked() -> None:
    scenes = [RandomScenario(seed=k, n_distractors=3, box_yaw_rad=0.8, n_cubes=2).draw() for k in range(30)]
    assert all(abs(s.box.yaw_rad) <= 0.8 for s in scenes)
    assert len({s.box.yaw_rad for s in scenes}) == 30
    assert sum(len(s.distractors) for s in scenes) >= 80, "three fit in nearly every scene"
    assert {d.kind for s in scenes for d in s.distractors} == set(DISTRACTOR_GEOMETRY)
    assert scenes[4] == RandomScenario(seed=4, n_distractors=3, box_yaw_rad=0.8, n_cubes=2).draw()
    with pytest.raises(ValidationError, match="less than or equal to 3"):
        RandomScenario(seed=1, n_distractors=4)
