"""Scoring from the twin's task signals, the rates, the Wilson intervals, and the report files."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from tests.harness import samples
from vlacell.contracts.messages import Header, ObjectPose, RobotState, SceneState, TaskStatus
from vlacell.tools.evaluation.plan import Score, Trial, load_suite
from vlacell.tools.evaluation.report import build, markdown, write_report
from vlacell.tools.evaluation.scoring import (
    MIN_HOLD_S,
    Rate,
    StampOrder,
    TrialScore,
    TrialWatch,
    approach_summary,
    rates,
    wilson,
)

T0 = 1_700_000_000_000_000_000
S = 1_000_000_000


@pytest.mark.parametrize(
    ("k", "n", "low", "high"),
    [(0, 10, 0.0, 0.2775), (5, 10, 0.2366, 0.7634), (9, 10, 0.5958, 0.9821), (10, 10, 0.7225, 1.0),
     (78, 100, 0.6893, 0.8500), (1, 1, 0.2065, 1.0)],
)  # fmt: skip
def test_wilson_intervals_match_known_values(k: int, n: int, low: float, high: float) -> None:
    interval = wilson(k, n)
    assert interval is not None
    assert interval[0] == pytest.approx(low, abs=5e-5) and interval[1] == pytest.approx(high, abs=5e-5)


def test_wilson_edge_cases() -> None:
    assert wilson(0, 0) is None and Rate(0, 0).percent is None and Rate(0, 0).interval is None
    with pytest.raises(ValueError, match="0 <= k <= n"):
        wilson(3, 2)
    assert Rate(3, 4).as_dict() == {"k": 3, "n": 4, "percent": 75.0, "ci95": [30.06, 95.44]}


def trial(test: str) -> Trial:
    return next(t for t in load_suite("smoke").trials if t.test == test)


def task(at_s: float, grasped: dict[str, bool], in_box: dict[str, bool] | None = None) -> TaskStatus:
    header = Header(stamp_ns=T0 + round(at_s * S), seq=0, source="robot")
    return TaskStatus(header=header, grasped=grasped, in_box=in_box or dict.fromkeys(grasped, False))


def feed(watch: TrialWatch, samples: list[TaskStatus]) -> TrialScore:
    for sample in samples:
        watch.task(sample)
    return watch.result()


def held(color: str, start_s: float, end_s: float, step_s: float = 0.1) -> list[TaskStatus]:
    n = round((end_s - start_s) / step_s)
    return [task(start_s + i * step_s, {color: True}) for i in range(n + 1)]


def test_a_pick_needs_a_hold_of_a_second_and_a_place_the_cube_in_the_box_at_the_end() -> None:
    t1 = trial("T1")
    brief = feed(
        TrialWatch(t1, T0), [*held("green", 1.0, 1.0 + MIN_HOLD_S - 0.2), task(2.0, {"green": False})]
    )
    assert not brief.picked and not brief.placed and brief.taken is None
    good = feed(TrialWatch(t1, T0), [*held("green", 1.0, 4.0), task(4.1, {"green": False}, {"green": True})])
    assert good.picked and good.placed and good.taken == "green"
    # dropped once, picked again (a recovery counts), but it ends outside the box
    drop = feed(TrialWatch(t1, T0), [*held("green", 1.0, 2.5), task(2.6, {"green": False}),
                                     *held("green", 3.0, 5.0), task(5.1, {"green": False})])  # fmt: skip
    assert drop.picked and not drop.placed
    rolled_in = feed(TrialWatch(t1, T0), [task(1.0, {"green": False}, {"green": True})])
    assert rolled_in.placed and not rolled_in.picked, "a place without a pick is a place; PASP excludes it"


def test_samples_before_the_trial_start_are_ignored() -> None:
    watch = TrialWatch(trial("T1"), T0 + 10 * S)
    score = feed(watch, [*held("green", 1.0, 4.0), task(4.1, {"green": False}, {"green": True})])
    assert not score.picked and not score.placed


@pytest.mark.parametrize(("limit_s", "placed"), [(4.0, False), (4.1, True)], ids=["after", "at-the-limit"])
def test_samples_after_the_time_limit_are_ignored(limit_s: float, placed: bool) -> None:
    """The cube lands at 4.1 s: with a 4 s limit the trial failed, whatever came in while it was being
    stopped; the positive control, a limit at the landing, counts it."""
    watch = TrialWatch(trial("T1"), T0, end_ns=T0 + round(limit_s * S))
    score = feed(watch, [*held("green", 1.0, 4.0), task(4.1, {"green": False}, {"green": True})])
    assert score.picked and score.placed is placed


def test_the_trial_ends_early_once_the_cube_rests_in_the_box_and_nothing_is_held() -> None:
    t1 = trial("T1")
    watch = TrialWatch(t1, T0)
    feed(watch, held("green", 1.0, 3.0))
    assert not watch.done()
    watch.task(task(3.1, {"green": True}, {"green": True}))  # still held: not done
    assert not watch.done()
    watch.task(task(3.2, {"green": False}, {"green": True}))
    assert not watch.done(), "resting for success_hold_s first"
    watch.task(task(3.2 + t1.success_hold_s, {"green": False}, {"green": True}))
    assert watch.done()


def test_choice_records_the_cube_taken_and_compliance_whether_it_was_the_named_one() -> None:
    t6, t7 = trial("T6"), trial("T7")
    assert t6.score is Score.CHOICE and t6.target is None and t7.score is Score.COMPLIANCE
    both = {"green": False, "gray": False}
    gray_first = [task(0.5, both), *[task(1 + i * 0.1, {"green": False, "gray": True}) for i in range(20)],
                  task(3.2, both, {"green": False, "gray": True})]  # fmt: skip
    chose = feed(TrialWatch(t6, T0), gray_first)
    assert chose.taken == "gray" and chose.picked and chose.placed and chose.correct is None
    complied = feed(TrialWatch(t7, T0), gray_first)  # T7 of the smoke suite names gray
    assert t7.target == "gray" and complied.correct is True and complied.correct_place is True
    green_first = [task(0.5, both), *[task(1 + i * 0.1, {"green": True, "gray": False}) for i in range(20)],
                   task(3.2, both, {"green": True, "gray": False})]  # fmt: skip
    wrong = feed(TrialWatch(t7, T0), green_first)
    assert wrong.taken == "green" and wrong.correct is False and wrong.placed and wrong.correct_place is False


def test_found_box_means_the_held_cube_came_over_the_box() -> None:
    t8 = trial("T8")
    bx, by = t8.scenario.box.position_m

    def scene(at_s: float, xy: tuple[float, float]) -> SceneState:
        objects = (
            ObjectPose(name="cube_green", kind="cube", color="green", position_m=(xy[0], xy[1], 0.1),
                       orientation_xyzw=(0.0, 0.0, 0.0, 1.0)),
            ObjectPose(name="box", kind="box", color="black", shape="square", position_m=(bx, by, 0.0),
                       orientation_xyzw=(0.0, 0.0, 0.0, 1.0)),
        )  # fmt: skip
        return SceneState(
            header=Header(stamp_ns=T0 + round(at_s * S), seq=0, source="robot"), objects=objects
        )

    far = TrialWatch(t8, T0)
    feed(far, held("green", 1.0, 3.0))
    far.scene(scene(2.0, (bx + 0.4, by)))
    assert far.result().found_box is False
    near = TrialWatch(t8, T0)
    feed(near, held("green", 1.0, 3.0))
    near.scene(scene(2.0, (bx + 0.05, by)))
    assert near.result().found_box is True and near.result().picked


def test_rates_count_places_over_all_trials_and_pasp_over_the_picked() -> None:
    def score(picked: bool, placed: bool, taken: str | None = None) -> TrialScore:
        return TrialScore(picked, placed, taken, None, None, None, 10.0)

    scores = [
        score(True, True, "green"),
        score(True, False, "green"),
        score(False, False),
        score(True, True, "gray"),
    ]
    r = rates(scores, cube_colors=("green", "gray"))
    assert (r.pick.k, r.pick.n, r.place.k, r.place.n, r.pasp.k, r.pasp.n) == (3, 4, 2, 4, 2, 3)
    assert r.extra["taken_green"].k == 2 and r.extra["taken_gray"].k == 1


def rows_for(suite_name: str, placed_every: int) -> list[dict[str, Any]]:
    rows = []
    for i, t in enumerate(load_suite(suite_name).trials):
        ok = i % placed_every == 0
        rows.append({"key": f"{t.id}#1", "trial": t.id, "test": t.test, "variant": t.variant, "rep": 1,
                     "picked": ok, "placed": ok, "taken": t.target or "green", "correct": None, "correct_place": None,
                     "found_box": ok if t.score is Score.FOUND_BOX else None, "duration_s": 12.0, "wall_s": 10.0,
                     "mcap": f"/r/{i}.mcap", "error": None})  # fmt: skip
    rows[-1] = {**rows[-1], "error": "OSError: the recorder is unreachable"}
    return rows


def test_the_report_holds_the_papers_layout_and_the_reference_figures(tmp_path: Path) -> None:
    suite = load_suite("paper")
    rows = rows_for("paper", placed_every=2)
    report = build(suite, rows, {"policy": "scripted", "command": "vlacell eval --suite paper"})
    assert [t["id"] for t in report["tests"]] == [f"T{i}" for i in range(1, 10)]
    t1 = report["tests"][0]
    assert [v["name"] for v in t1["variants"]] == ["box zone 1", "box zone 7", "box zone 6"]
    assert t1["variants"][0]["reference"] == {"pick": 90, "place": 90} and t1["variants"][0]["n"] == 10
    aggregates = report["aggregates"]
    assert aggregates["ID"]["tests"] == ["T1", "T3", "T4"] and aggregates["OOD"]["tests"] == [
        "T2",
        "T5",
        "T8",
        "T9",
    ]
    assert aggregates["all"]["n"] == 120 + 64 - 1, "the trial that did not run is left out"
    assert aggregates["ID"]["reference"]["place"] == 72.5
    assert report["errors"] == [{"key": rows[-1]["key"], "error": "OSError: the recorder is unreachable"}]
    md = markdown(report)
    assert (
        "| ID | 120 |" in md
        and "78.33 / 72.5 / 92.47" in md
        and "## T9:" in md
        and "Trials that did not run" in md
    )
    paths = write_report(tmp_path, report)
    assert [p.name for p in paths] == ["report.json", "report.md", "chart.png"]
    assert json.loads(paths[0].read_text())["suite"] == "paper"
    png = paths[2].read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    import matplotlib.image

    image = matplotlib.image.imread(paths[2])
    assert image.shape[0] > 300 and image.shape[1] > 600


def robot_at(at_s: float, xyz: tuple[float, float, float], opening_m: float = 0.025) -> RobotState:
    state = samples.robot_state(stamp_ns=T0 + round(at_s * S))
    return state.model_copy(update={"tcp_position_m": xyz, "gripper_position_m": opening_m})


def cubes_at(at_s: float, cubes: dict[str, tuple[float, float, float]]) -> SceneState:
    objects = tuple(
        ObjectPose(
            name=f"cube_{c}", kind="cube", color=c, position_m=p, orientation_xyzw=(0.0, 0.0, 0.0, 1.0)
        )
        for c, p in cubes.items()
    )
    return SceneState(header=Header(stamp_ns=T0 + round(at_s * S), seq=0, source="robot"), objects=objects)


def test_the_approach_is_the_closest_horizontal_tcp_distance_to_the_named_cube_and_where_the_gripper_closed() -> (
    None
):
    t1 = trial("T1")
    assert t1.target == "green"
    watch = TrialWatch(t1, T0)
    watch.robot(robot_at(0.1, (0.5, 0.0, 0.02)))  # before any scene: nothing to measure against
    assert watch.result().approach_m is None
    watch.scene(cubes_at(0.2, {"green": (0.5, 0.0, 0.02), "red": (0.3, 0.0, 0.02)}))
    watch.robot(robot_at(-1.0, (0.5, 0.0, 0.02)))  # before the trial started: ignored
    watch.robot(robot_at(0.5, (0.3, 0.0, 0.2)))  # right over the other cube: 20 cm from the named one
    assert watch.result().approach_m == pytest.approx(0.2) and watch.result().closed_at_m is None
    watch.robot(robot_at(1.0, (0.48, 0.0, 0.05)))
    watch.robot(robot_at(1.5, (0.47, 0.04, 0.03), opening_m=0.01))  # closed 5 cm off, 1 cm above the centre
    watch.robot(robot_at(1.6, (0.5, 0.03, 0.03), opening_m=0.005))  # closed 3 cm off: the closest closed
    watch.robot(robot_at(2.0, (0.49, 0.0, 0.06)))  # open again, 1 cm off: the closest approach
    score = watch.result()
    assert score.approach_m == pytest.approx(0.01)
    assert score.closed_at_m == pytest.approx(0.03) and score.closed_above_m == pytest.approx(0.01)


def test_without_a_named_cube_the_approach_is_to_the_nearest_and_a_held_cube_reads_as_closed() -> None:
    t6 = trial("T6")
    assert t6.target is None
    watch = TrialWatch(t6, T0)
    watch.scene(cubes_at(0.1, {"green": (0.5, 0.0, 0.02), "gray": (0.3, 0.0, 0.02)}))
    watch.robot(robot_at(0.5, (0.31, 0.0, 0.2)))
    watch.robot(robot_at(1.0, (0.3, 0.0, 0.02), opening_m=0.02))  # closed on a 4 cm cube: 20 of 25 mm open
    score = watch.result()
    assert score.approach_m == pytest.approx(0.0) and score.closed_at_m == pytest.approx(0.0)
    open_wide = TrialWatch(t6, T0)  # positive control: 24 of 25 mm is open
    open_wide.scene(cubes_at(0.1, {"green": (0.5, 0.0, 0.02)}))
    open_wide.robot(robot_at(0.5, (0.5, 0.0, 0.1)))
    open_wide.robot(robot_at(1.0, (0.5, 0.0, 0.02), opening_m=0.024))
    assert open_wide.result().approach_m == pytest.approx(0.0) and open_wide.result().closed_at_m is None


def test_the_approach_summary_takes_the_trials_that_measured_it() -> None:
    def score(approach_cm: float | None, closed_cm: float | None = None) -> TrialScore:
        return TrialScore(False, False, None, None, None, None, 10.0,
                          approach_m=None if approach_cm is None else approach_cm / 100,
                          closed_at_m=None if closed_cm is None else closed_cm / 100)  # fmt: skip

    summary = approach_summary([score(12.0), score(2.0, 2.5), score(5.0, 4.0), score(None), score(0.5, 0.5)])
    assert summary["measured"] == 4
    assert summary["approach_cm"] == {"median": 3.5, "min": 0.5, "max": 12.0}
    assert summary["closed_at_cm_median"] == 2.5
    assert summary["closed_near"]["k"] == 2 and summary["closed_near"]["n"] == 4
    none = approach_summary([score(None)])
    assert none["measured"] == 0 and none["approach_cm"] is None and none["closed_at_cm_median"] is None


def test_the_report_shows_the_approach_where_it_was_measured() -> None:
    suite = load_suite("paper")
    rows = rows_for("paper", placed_every=2)
    plain = markdown(build(suite, rows, {"policy": "scripted"}))
    assert "closest approach cm" not in plain, "rows from before the approach existed: no empty columns"
    for i, row in enumerate(rows):
        row.update(approach_m=0.01 * (i % 5), closed_at_m=0.02 if i % 2 else None, closed_above_m=0.005)
    report = build(suite, rows, {"policy": "act"})
    t1 = report["tests"][0]
    assert t1["variants"][0]["approach"]["measured"] == 10
    assert t1["total"]["approach"]["approach_cm"] == {"median": 2.0, "min": 0.0, "max": 4.0}
    md = markdown(report)
    assert "| closest approach cm, median [min-max] | closed within 3 cm |" in md
    assert "| 2.0 [0.0-4.0] | 50.0 [" in md, md[:3000]
    assert "| 2.0 (+0.5) |" in md, "a trial's closed-at distance with its height"


def test_the_stamp_order_releases_a_sample_once_every_stream_caught_up_ties_in_stream_order() -> None:
    order = StampOrder(("task", "scene", "robot"))
    order.add("robot", 5, "r5")
    order.add("robot", 7, "r7")
    order.add("task", 6, "t6")
    assert order.ready() == [], "no scene yet: a scene of stamp <= 5 may still come"
    order.add("scene", 5, "s5")
    assert order.ready() == [("scene", "s5"), ("robot", "r5")], "the scene of an instant before its states"
    assert order.newest("robot") == 7 and order.newest("scene") == 5
    order.add("scene", 7, "s7")
    assert order.ready() == [("task", "t6")], "up to the slowest stream (task at 6)"
    order.add("task", 7, "t7")
    assert order.ready() == [("task", "t7"), ("scene", "s7"), ("robot", "r7")]
    order.add("robot", 9, "r9")
    assert order.ready() == [] and order.flush() == [("robot", "r9")] and order.flush() == []


def test_in_stamp_order_a_state_is_measured_against_the_scene_of_its_instant() -> None:
    """The cube moves between two scenes; the state of 1.05 s arrives before the scene of 1.0 s. Fed in arrival
    order it meets the old scene (20 cm off); through the stamp order the scene of its instant (on the cube)."""
    t1 = trial("T1")
    arrivals = [("scene", cubes_at(0.9, {"green": (0.3, 0.0, 0.02)})), ("robot", robot_at(1.05, (0.5, 0.0, 0.1))),
                ("scene", cubes_at(1.0, {"green": (0.5, 0.0, 0.02)})), ("robot", robot_at(1.1, (0.5, 0.0, 0.1))),
                ("task", task(1.1, {"green": False}))]  # fmt: skip
    naive = TrialWatch(t1, T0)
    naive.scene(arrivals[0][1])  # type: ignore[arg-type]
    naive.robot(arrivals[1][1])  # type: ignore[arg-type]
    assert naive.result().approach_m == pytest.approx(0.2), "the positive control: arrival order misleads"
    ordered, order = TrialWatch(t1, T0), StampOrder(("task", "scene", "robot"))
    for stream, item in arrivals[:4]:
        order.add(stream, item.header.stamp_ns, item)
    assert order.ready() == [], "no task sample yet"
    order.add("task", arrivals[4][1].header.stamp_ns, arrivals[4][1])
    released = order.ready() + order.flush()  # (the flush: the trial's end)
    assert [s for s, _ in released] == ["scene", "scene", "robot", "task", "robot"]
    for stream, sample in released:
        getattr(ordered, stream)(sample)
    assert ordered.result().approach_m == pytest.approx(0.0)


def test_the_trial_ends_when_the_task_is_done_and_what_follows_does_not_count() -> None:
    t1 = trial("T1")
    watch = TrialWatch(t1, T0)
    feed(watch, [*held("green", 1.0, 3.0), task(3.1, {"green": False}, {"green": True})])
    done_at = 3.1 + t1.success_hold_s
    watch.task(task(done_at, {"green": False}, {"green": True}))
    assert watch.done() and watch.ended_ns == T0 + round(done_at * S)
    watch.task(task(done_at + 0.5, {"green": False}, {"green": True}))  # while the episode is being stopped
    watch.robot(robot_at(done_at + 0.2, (0.9, 0.9, 0.5)))
    score = watch.result()
    assert score.placed and score.duration_s == pytest.approx(done_at), "the trial's time ends at done"


@pytest.mark.parametrize(("meta", "says"), [
    ({"lockstep": True, "lockstep_mode": "exact", "lockstep_budget_ms": 50.0}, "exact lockstep (every chunk"),
    ({"lockstep": True, "lockstep_mode": "overlap", "merge_strategy": "temporal_ensemble"},
     "overlapping lockstep"),
    ({"lockstep": False, "lockstep_mode": None}, "paced to wall time"),
])  # fmt: skip
def test_the_report_says_how_the_twin_kept_time_with_the_policy(meta: dict[str, Any], says: str) -> None:
    suite = load_suite("smoke")
    md = markdown(build(suite, rows_for("smoke", placed_every=1), {"policy": "scripted", **meta}))
    line = next(ln for ln in md.splitlines() if ln.startswith("- the twin: "))
    assert says in line and ("50 ms" in line) is (meta.get("lockstep_budget_ms") == 50.0)
    assert (meta.get("merge_strategy") or "weighted_average") in line
    old = markdown(build(suite, rows_for("smoke", placed_every=1), {"policy": "scripted"}))
    assert "- the twin: " not in old, "a report from before says nothing rather than a guess"
