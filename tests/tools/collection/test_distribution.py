"""The collection plan: drawn deterministically from a distribution, every scene valid, the kinds and the grid
covered as the distribution says, recoveries carried into the scenes, bad distributions refused clearly."""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import pytest

from vlacell.contracts.scenario import CUBE_AREA_M, CUBE_GRID, DISTRACTOR_CLEARANCE_M, grid_point
from vlacell.tools.collection.distribution import (
    Distribution,
    DistributionError,
    draw_plan,
    load_distribution,
)
from vlacell.tools.evaluation.plan import SuiteSpec, expand


def plan(dist: Distribution, episodes: int, seed: int = 0):  # type: ignore[no-untyped-def]
    return expand(SuiteSpec.model_validate(draw_plan(dist, episodes, seed)))


def test_the_same_seed_draws_the_same_plan_and_another_seed_another() -> None:
    dist = load_distribution("reference")
    assert draw_plan(dist, 30, 4) == draw_plan(dist, 30, 4)
    assert draw_plan(dist, 30, 4) != draw_plan(dist, 30, 5)


def test_the_reference_distribution_covers_the_grid_and_the_kinds() -> None:
    suite = plan(load_distribution("reference"), 200, seed=1)
    assert len(suite.trials) == 200
    kinds = Counter(t.test for t in suite.trials)
    assert 0.6 < kinds["single"] / 200 < 0.85
    assert kinds["colour"] > 5 and kinds["several"] > 10 and kinds["recovery"] > 8
    # every 25 episodes visit all 25 grid cells once (the first cube sits within the jitter of its cell)
    cells = []
    for trial in suite.trials:
        x, y = trial.scenario.cube(trial.target).position_m if trial.test != "several" else (0, 0)
        if trial.test == "several":
            continue
        cells.append(min(range(CUBE_GRID**2), key=lambda c: (grid_point(*divmod(c, CUBE_GRID))[0] - x) ** 2
                         + (grid_point(*divmod(c, CUBE_GRID))[1] - y) ** 2))  # fmt: skip
    assert len(set(cells)) == CUBE_GRID**2
    (x0, x1), (y0, y1) = CUBE_AREA_M
    for trial in suite.trials:
        assert trial.target in trial.cubes and trial.target in trial.prompt
        assert trial.scenario.box.color == "blue" and trial.scenario.box.shape == "square"
        cube = trial.scenario.cubes[0]
        assert x0 - 0.02 <= cube.position_m[0] <= x1 + 0.02 and y0 - 0.02 <= cube.position_m[1] <= y1 + 0.02
    recovery = [t for t in suite.trials if t.test == "recovery"]
    assert all(t.scenario.grasp_slips == 1 for t in recovery)
    assert all(t.scenario.grasp_slips == 0 for t in suite.trials if t.test != "recovery")
    assert all(t.time_limit_s > 40.0 for t in recovery)
    starts = {t.scenario.start_joints_rad for t in suite.trials}
    assert len(starts) == 200, "every episode has its own jittered start"


def test_visual_randomisation_goes_into_the_scenes_when_asked() -> None:
    look = {"light_scale": (0.7, 1.3), "table_rgb_jitter": 0.08, "camera_shift_m": 0.01}
    dist = Distribution.model_validate(load_distribution("reference").model_dump() | {"appearance": look})
    looks = [t.scenario.appearance for t in plan(dist, 20).trials]
    assert len({a.light_scale for a in looks}) == 20
    assert all(0.7 <= a.light_scale <= 1.3 and a.table_rgb is not None for a in looks)
    assert all(max(abs(c) for c in a.camera_shift_m) <= 0.01 for a in looks)
    plain = [t.scenario.appearance for t in plan(load_distribution("reference"), 5).trials]
    assert all(a.light_scale == 1.0 and a.table_rgb is None for a in plain), (
        "positive control: off by default"
    )


def test_a_plan_drawn_before_yaw_and_distractors_existed_is_drawn_the_same() -> None:
    """Options at 0 draw nothing: a collection made earlier resumes on the same plan (pinned episode 3 of seed
    1, drawn before box yaw and distractors were added)."""
    variant = draw_plan(load_distribution("reference"), 50, 1)["tests"][0]["variants"][3]
    assert variant["box"] == {
        "at": [0.8201061641791171, 0.0038647833398254908],
        "color": "blue",
        "shape": "square",
    }
    assert variant["trials"][0]["at"] == [[0.5082402644161643, -0.14326357213253277, 5.942385727923522]]
    assert "distractors" not in variant["trials"][0]


def test_the_varied_distribution_turns_the_box_and_adds_distractors_clear_of_the_cubes() -> None:
    suite = plan(load_distribution("varied"), 60, seed=2)
    yaws = [t.scenario.box.yaw_rad for t in suite.trials]
    assert max(abs(y) for y in yaws) <= math.radians(45.0) + 1e-9
    assert len({round(y, 6) for y in yaws}) == 60, "every episode turns the box its own way"
    counts = Counter(len(t.scenario.distractors) for t in suite.trials)
    assert set(counts) <= {0, 1, 2, 3} and counts[3] > 5 and counts[0] > 5
    kinds = {d.kind for t in suite.trials for d in t.scenario.distractors}
    assert kinds == {"can", "puck", "bar"}
    assert {t.scenario.box.shape for t in suite.trials} == {"square", "round", "cardboard"}
    for trial in suite.trials:  # the scenes were validated on expansion; check the clearance directly too
        for d in trial.scenario.distractors:
            for cube in trial.scenario.cubes:
                edge = math.dist(d.position_m, cube.position_m) - d.geometry.footprint_radius_m
                assert edge >= DISTRACTOR_CLEARANCE_M
            assert not trial.scenario.box.covers(*d.position_m, margin_m=d.geometry.footprint_radius_m)
        for cube in trial.scenario.cubes:
            assert not trial.scenario.box.covers(*cube.position_m)
    plain = plan(load_distribution("reference"), 10).trials
    assert all(t.scenario.box.yaw_rad == 0.0 and not t.scenario.distractors for t in plain), (
        "positive control"
    )


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"single": 0.0, "other_colour": 0.0, "several": 0.0}, "must be positive"),
        ({"box_zones": [0, 10]}, "box zones are 1-9"),
        ({"recovery": 1.5}, "less than or equal to 1"),
        ({"distractors": [2, 1]}, "fewest, most"),
        ({"distractors": [0, 4]}, "most <= 3"),
        ({"box_yaw_deg": 120}, "less than or equal to 90"),
    ],
    ids=[
        "no-kind",
        "bad-zone",
        "bad-fraction",
        "distractors-reversed",
        "too-many-distractors",
        "yaw-too-large",
    ],
)
def test_bad_distributions_are_refused_with_the_reason(
    tmp_path: Path, change: dict[str, object], message: str
) -> None:
    data = load_distribution("reference").model_dump() | change
    path = tmp_path / "bad.yaml"
    import yaml

    path.write_text(yaml.safe_dump(data))
    with pytest.raises(DistributionError, match=message):
        load_distribution(str(path))


def test_unknown_names_and_counts_are_refused() -> None:
    with pytest.raises(DistributionError, match="not one of reference"):
        load_distribution("nope")
    with pytest.raises(DistributionError, match="at least 1"):
        draw_plan(load_distribution("reference"), 0, 0)
