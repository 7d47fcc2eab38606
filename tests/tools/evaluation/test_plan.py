"""Every case of every shipped suite builds a valid scene; a broken suite is refused naming the trial."""

from __future__ import annotations

import math
import os
from collections import Counter
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest
import yaml

from vlacell.contracts.scenario import BOX_GEOMETRY, MIN_CUBE_SPACING_M, zone_centre
from vlacell.robot.safety import SafetyLimits
from vlacell.tools.evaluation.plan import SHIPPED, ZONE_RADIUS_M, Score, SuiteError, load_suite, suite_path

#: the reference's test plan: trials per test (10 per row, 6 for T8 and T9)
PAPER_TRIALS = {"T1": 30, "T2": 30, "T3": 60, "T4": 30, "T5": 10, "T6": 20, "T7": 40, "T8": 12, "T9": 12}


def test_the_paper_suite_is_the_reference_plan() -> None:
    suite = load_suite("paper")
    assert Counter(t.test for t in suite.trials) == PAPER_TRIALS
    assert {t.id: t.group for t in suite.spec.tests} == {
        "T1": "ID", "T2": "OOD", "T3": "ID", "T4": "ID", "T5": "OOD", "T6": None, "T7": None, "T8": "OOD",
        "T9": "OOD",
    }  # fmt: skip
    assert suite.spec.reference.aggregates["ID"] == {"pick": 78.33, "place": 72.5, "pasp": 92.47}
    assert len({t.id for t in suite.trials}) == len(suite.trials)
    by_test = {t.test: [x for x in suite.trials if x.test == t.test] for t in suite.trials}
    assert {t.scenario.cubes[0].color for t in by_test["T4"]} == {"yellow", "blue", "gray"}
    assert {t.scenario.cubes[0].color for t in by_test["T5"]} == {"orange"}
    assert {t.start for t in by_test["T3"]} == {f"rc{i}" for i in range(1, 7)}
    assert {t.scenario.box.color for t in by_test["T8"]} == {"black", "orange"}
    assert {t.scenario.box.shape for t in by_test["T9"]} == {"round", "cardboard"}
    assert {t.score for t in by_test["T6"]} == {Score.CHOICE} and {t.score for t in by_test["T7"]} == {
        Score.COMPLIANCE
    }


@pytest.mark.parametrize("name", SHIPPED)
def test_every_case_builds_a_valid_scene(name: str) -> None:
    """Cubes on the table and in reach (the scenario model checks both), nothing overlapping, the box inside
    its zone, the prompt naming what the scene shows."""
    suite = load_suite(name)
    assert suite.trials
    for trial in suite.trials:
        scene = trial.scenario
        box = scene.box
        for i, a in enumerate(scene.cubes):
            dx, dy = a.position_m[0] - box.position_m[0], a.position_m[1] - box.position_m[1]
            assert not BOX_GEOMETRY[box.shape].covers(dx, dy, margin_m=MIN_CUBE_SPACING_M / 2), trial.id
            for b in scene.cubes[i + 1 :]:
                assert math.dist(a.position_m, b.position_m) >= MIN_CUBE_SPACING_M, trial.id
        if trial.box_label.startswith("zone "):
            zone = int(trial.box_label.split()[1])
            assert math.dist(box.position_m, zone_centre(zone)) <= ZONE_RADIUS_M, trial.id
        prompt = trial.prompt
        assert prompt.endswith(f"the {'cardboard' if box.shape == 'cardboard' else box.color} box."), prompt
        if trial.target is None:
            assert prompt.startswith("Pick up the cube") and len(scene.cubes) > 1
        else:
            assert f"the {trial.target} cube" in prompt and trial.target in {c.color for c in scene.cubes}


@pytest.mark.parametrize("name", SHIPPED)
def test_every_start_configuration_points_the_gripper_down_inside_the_workspace(name: str) -> None:
    """Checked on the twin itself: reset to each start, read the TCP."""
    from vlacell.robot.twin.sim import TwinConfig, TwinSim

    suite = load_suite(name)
    limits = SafetyLimits()
    sim = TwinSim(TwinConfig(stamp_epoch_ns=1_000_000_000))
    try:
        for start, joints in suite.spec.starts.items():
            trial = next((t for t in suite.trials if t.start == start), suite.trials[0])
            sim.reset(trial.scenario.model_copy(update={"start_joints_rad": joints}))
            state = sim.state()
            x, y, z, w = state.tcp_orientation_xyzw
            # the TCP's z axis in the base frame (third column of the rotation matrix)
            tool_z = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
            assert tool_z[2] < -math.cos(math.radians(5)), f"{start}: the gripper points {tool_z}"
            p = state.tcp_position_m
            assert all(
                lo <= v <= hi
                for v, lo, hi in zip(p, limits.workspace_min_m, limits.workspace_max_m, strict=True)
            )
            assert p[2] >= 0.2, f"{start}: the TCP starts {p[2]:.2f} m above the table"
    finally:
        sim.close()


def _write(tmp_path: Path, mutate: dict[str, object]) -> Path:
    data = yaml.safe_load(suite_path("smoke").read_text())
    test = data["tests"][0]
    variant = test["variants"][0]
    for key, value in mutate.items():
        where, _, field = key.partition(".")
        {"suite": data, "test": test, "variant": variant, "trial": variant["trials"][0]}[where][field] = value
    path = tmp_path / "suite.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_the_file_as_shipped_loads(tmp_path: Path) -> None:
    assert len(load_suite(str(_write(tmp_path, {}))).trials) == len(load_suite("smoke").trials)


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        ({"trial.at": [[5.0, 0.0, 0.0]]}, "T1/box zone 1/01: .*off the table"),
        ({"trial.at": [[0.42, 0.38, 0.0]]}, "T1/box zone 1/01: .*overlaps"),
        ({"trial.at": [[0.6, 0.0, 0.0], [0.6, 0.0, 0.0]]}, "1 cubes .* need 1 positions"),
        ({"variant.start": "rc99"}, "unknown start configuration 'rc99'"),
        ({"variant.target": "yellow"}, "the target yellow is not among the cubes"),
        ({"variant.box": {"zone": 10}}, r"tests\.0\.variants\.0\.box\.zone"),
        ({"test.score": "vibes"}, "score"),
        ({"suite.time_limit_s": -1}, "time_limit_s"),
        ({"trial.distractors": [{"kind": "can", "color": "red", "at": [0.45, 0.0, 0.0]}]},
         "T1/box zone 1/01: .*from the green cube's centre"),
    ],
    ids=["off-table", "in-the-box", "positions-vs-cubes", "unknown-start", "target-absent", "zone-10",
         "unknown-score", "negative-limit", "distractor-at-the-cube"],
)  # fmt: skip
def test_a_broken_suite_is_refused_with_the_reason(
    tmp_path: Path, mutate: dict[str, object], message: str
) -> None:
    with pytest.raises(SuiteError, match=message):
        load_suite(str(_write(tmp_path, mutate)))


def test_a_trial_can_turn_the_box_and_add_distractors(tmp_path: Path) -> None:
    suite = load_suite("smoke")
    trial0 = suite.trials[0]  # the green cube at (0.40, 0.00) m, the box in zone 1 (0.42, 0.38) m
    far = (0.40, -0.20)
    mutate: dict[str, object] = {
        "variant.box": {"zone": 1, "yaw_deg": 30.0},
        "trial.distractors": [{"kind": "bar", "color": "purple", "at": [far[0], far[1], 45.0]}],
    }
    scene = load_suite(str(_write(tmp_path, mutate))).trials[0].scenario
    assert scene.box.yaw_rad == pytest.approx(math.radians(30.0))
    assert [(d.kind, d.color, d.position_m) for d in scene.distractors] == [("bar", "purple", far)]
    assert scene.distractors[0].yaw_rad == pytest.approx(math.pi / 4)
    assert trial0.scenario.box.yaw_rad == 0.0 and trial0.scenario.distractors == (), "positive control"


def test_missing_and_unreadable_suites_are_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(SuiteError, match="not one of paper, smoke and not a file"):
        load_suite("nope")
    bad = tmp_path / "bad.yaml"
    bad.write_text("tests: [unclosed")
    with pytest.raises(SuiteError, match="cannot read suite"):
        load_suite(str(bad))
