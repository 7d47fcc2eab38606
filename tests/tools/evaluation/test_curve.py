"""The learning curve's pieces: checkpoints found in lerobot-train's layout, points with Wilson intervals,
the chart written. (The loop test runs the whole command on real checkpoints.)"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from vlacell.tools.evaluation import cli
from vlacell.tools.evaluation.curve import checkpoints, main, plot, point
from vlacell.tools.evaluation.plan import load_suite


def test_numbered_checkpoints_are_found_in_step_order_and_last_is_skipped(tmp_path: Path) -> None:
    for name in ("010000", "002000", "last", "004000"):
        model = tmp_path / "checkpoints" / name / "pretrained_model"
        model.mkdir(parents=True)
        (model / "model.safetensors").write_bytes(b"x")
    (tmp_path / "checkpoints" / "006000" / "pretrained_model").mkdir(parents=True)  # half written: no weights
    assert [step for step, _ in checkpoints(tmp_path)] == [2000, 4000, 10000]


def test_a_point_counts_the_trials_that_ran_with_their_intervals(tmp_path: Path) -> None:
    rows: list[dict[str, Any]] = [
        {"picked": True, "placed": True},
        {"picked": True, "placed": False},
        {"picked": False},
        {"error": "TimeoutError"},
    ]
    p = point(3000, rows)
    assert p["trials"] == 3 and p["errors"] == 1
    assert p["placed"]["k"] == 1 and p["placed"]["percent"] == pytest.approx(100 / 3)
    low, high = p["placed"]["ci95"]
    assert 0 < low < 100 / 3 < high < 100
    assert point(1, [])["placed"]["percent"] is None
    plot([point(1000, rows), point(2000, rows[:1])], "test", tmp_path / "curve.png")
    assert (tmp_path / "curve.png").read_bytes()[:4] == b"\x89PNG"


def test_a_run_without_checkpoints_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--run", str(tmp_path), "--out", str(tmp_path / "c")]) == 2
    assert "no checkpoints" in capsys.readouterr().err


def test_the_chart_takes_points_whose_interval_ends_round_past_the_value(tmp_path: Path) -> None:
    """k = 0 and k = n: the Wilson interval's end equals the value up to rounding (once a negative error bar)."""
    zero = point(1000, [{"picked": False, "placed": False}] * 6)
    full = point(2000, [{"picked": True, "placed": True}] * 6)
    zero["placed"]["ci95"][0] = 1e-15  # a hair above the value 0
    full["placed"]["ci95"][1] = 100.0 - 1e-13  # a hair below the value 100
    plot([zero, full], "edges", tmp_path / "edges.png")
    assert (tmp_path / "edges.png").is_file()


def test_a_point_carries_how_near_the_trials_came_and_the_chart_plots_it_below(tmp_path: Path) -> None:
    rows: list[dict[str, Any]] = [
        {"picked": False, "placed": False, "approach_m": 0.12},
        {"picked": False, "placed": False, "approach_m": 0.02, "closed_at_m": 0.025},
        {"picked": True, "placed": False, "approach_m": 0.005, "closed_at_m": 0.005},
        {"error": "TimeoutError", "approach_m": 0.0},
    ]
    p = point(7000, rows)
    assert p["approach"]["measured"] == 3 and p["approach"]["approach_cm"]["median"] == 2.0
    assert p["approach"]["closed_near"]["k"] == 2
    plain = tmp_path / "plain.png"
    plot([point(1000, [{"picked": False}])], "no approach", plain)
    both = tmp_path / "both.png"
    plot([point(3000, rows[:1]), p], "with approach", both)
    import matplotlib.image

    assert matplotlib.image.imread(both).shape[0] > 1.4 * matplotlib.image.imread(plain).shape[0], (
        "a second panel"
    )


def test_a_finished_point_is_reused_only_with_the_same_settings(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model = tmp_path / "run" / "checkpoints" / "001000" / "pretrained_model"
    model.mkdir(parents=True)
    (model / "model.safetensors").write_bytes(b"x")
    point_dir = tmp_path / "curve" / "001000"
    point_dir.mkdir(parents=True)
    suite = load_suite("smoke")
    rows = [{"key": f"{t.id}#1", "trial": t.id, "test": t.test, "variant": t.variant, "rep": 1, "picked": i == 0,
             "placed": i == 0, "taken": t.target or "green", "duration_s": 9.0, "wall_s": 9.0, "error": None}
            for i, t in enumerate(suite.trials)]  # fmt: skip
    (point_dir / "trials.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    ran = ["--suite", "smoke", "--policy-path", str(model), "--chunk-request-threshold", "0.5",
           "--lockstep-mode", "overlap"]  # fmt: skip
    settings = cli.outcome_settings(cli._parser().parse_args(ran), suite)
    (point_dir / cli.SETTINGS_FILE).write_text(json.dumps({"settings": settings, "commands": ["first"]}))
    curve = ["--run", str(tmp_path / "run"), "--suite", "smoke", "--out", str(tmp_path / "curve")]
    assert main([*curve, "--chunk-request-threshold", "0.9", "--lockstep-mode", "overlap"]) == 2
    assert "chunk_request_threshold=0.5 (now 0.9)" in capsys.readouterr().err
    assert main([*curve, "--chunk-request-threshold", "0.5"]) == 2, "the point ran overlapping lockstep"
    assert "lockstep_mode='overlap' (now 'exact')" in capsys.readouterr().err
    assert not (tmp_path / "curve" / "curve.json").exists()
    # the same settings: nothing runs again
    assert main([*curve, "--chunk-request-threshold", "0.5", "--lockstep-mode", "overlap"]) == 0
    points = json.loads((tmp_path / "curve" / "curve.json").read_text())["points"]
    assert [(p["step"], p["trials"], p["placed"]["k"]) for p in points] == [(1000, len(rows), 1)]
