"""The evaluation cell's launch plan, built from the options, and what ``--resume`` accepts (no processes
started)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from vlacell.tools.evaluation import cli
from vlacell.tools.evaluation.plan import load_suite
from vlacell.tools.evaluation.runner import EvalOptions, cell_plan

REPO = Path(__file__).resolve().parents[3]


def test_the_chunk_request_threshold_reaches_the_robot_and_is_left_out_by_default(tmp_path: Path) -> None:
    suite = load_suite("smoke")
    default = cell_plan(EvalOptions(suite=suite, out=tmp_path), 0)
    assert "--chunk-request-threshold" not in default.extra_args["robot"], "the robot's own default"
    eager = cell_plan(EvalOptions(suite=suite, out=tmp_path, chunk_request_threshold=0.9), 0)
    robot = list(eager.extra_args["robot"])
    assert robot[robot.index("--chunk-request-threshold") + 1] == "0.9"
    assert eager.lockstep and default.lockstep


def test_exact_lockstep_and_the_merge_strategy_reach_the_robot(tmp_path: Path) -> None:
    suite = load_suite("smoke")
    default = list(cell_plan(EvalOptions(suite=suite, out=tmp_path), 0).extra_args["robot"])
    assert "--lockstep-exact" in default, "evaluation is exact unless told"
    assert "--merge-strategy" not in default, "the robot's own default"
    overlap = cell_plan(EvalOptions(suite=suite, out=tmp_path, lockstep_exact=False,
                                    merge_strategy="temporal_ensemble"), 0)  # fmt: skip
    robot = list(overlap.extra_args["robot"])
    assert "--lockstep-exact" not in robot and overlap.lockstep
    assert robot[robot.index("--merge-strategy") + 1] == "temporal_ensemble"
    paced = list(cell_plan(EvalOptions(suite=suite, out=tmp_path, lockstep=False), 0).extra_args["robot"])
    assert "--lockstep-exact" not in paced, "no lockstep, nothing to be exact about"


@pytest.mark.parametrize(("text", "ok"), [("0.9", True), ("0", True), ("1", True), ("1.5", False),
                                          ("-0.1", False), ("nan", False), ("most", False)])  # fmt: skip
def test_the_threshold_is_a_fraction(text: str, ok: bool, capsys: pytest.CaptureFixture[str]) -> None:
    if ok:
        args = cli._parser().parse_args(["--chunk-request-threshold", text])
        assert args.chunk_request_threshold == float(text)
        return
    with pytest.raises(SystemExit) as exit_info:
        cli._parser().parse_args(["--chunk-request-threshold", text])
    assert exit_info.value.code == 2 and "a fraction in [0, 1]" in capsys.readouterr().err


def finished_run(out: Path, argv: list[str]) -> None:
    """An ``--out`` as a run of ``argv`` over the smoke suite leaves it when every trial is done (nothing of it
    runs again on ``--resume``, so no cell starts)."""
    suite = load_suite("smoke")
    out.mkdir()
    rows = [{"key": f"{t.id}#1", "trial": t.id, "test": t.test, "variant": t.variant, "rep": 1, "picked": True,
             "placed": True, "taken": t.target or "green", "correct": None, "correct_place": None,
             "found_box": None, "duration_s": 12.0, "wall_s": 10.0, "mcap": f"/r/{i}.mcap", "error": None}
            for i, t in enumerate(suite.trials)]  # fmt: skip
    (out / "trials.jsonl").write_text("".join(json.dumps(row) + "\n" for row in rows))
    settings = cli.outcome_settings(cli._parser().parse_args(argv), suite)
    (out / cli.SETTINGS_FILE).write_text(
        json.dumps({"settings": settings, "commands": ["vlacell eval first"]})
    )


BASE = ["--suite", "smoke", "--policy", "random", "--time-limit-s", "30"]
CHECKPOINT = ["--suite", "smoke", "--policy-path", "/ckpt", "--time-limit-s", "30"]


@pytest.mark.parametrize(("first", "other", "key"), [
    (BASE, ["--time-limit-s", "40"], "time_limit_s"),
    (BASE, ["--chunk-request-threshold", "0.9"], "chunk_request_threshold"),
    (BASE, ["--policy", "scripted"], "policy"),
    (BASE, ["--seed", "3"], "seed"),
    (CHECKPOINT, ["--resize-images"], "resize_images"),
    (BASE, ["--camera-size", "320x240"], "camera_size"),
    (BASE, ["--no-lockstep"], "lockstep"),
    (BASE, ["--lockstep-budget-ms", "50"], "lockstep_budget_ms"),
    (BASE, ["--trials-per-case", "2"], "trials_per_case"),
    (BASE, ["--merge-strategy", "temporal_ensemble"], "merge_strategy"),
    (BASE, ["--lockstep-mode", "overlap"], "lockstep_mode"),
    ([*BASE, "--no-lockstep"], ["--parallel", "2"], "parallel"),  # paced to wall time, cells share the cores
])  # fmt: skip
def test_a_resume_with_settings_that_change_the_outcome_is_refused(
    tmp_path: Path, first: list[str], other: list[str], key: str, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "eval"
    finished_run(out, first)
    before = (out / cli.SETTINGS_FILE).read_text()
    assert cli.main([*first, *other, "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err
    assert f"{key}=" in err and "would mix two runs" in err, err
    assert (out / cli.SETTINGS_FILE).read_text() == before and not (out / "report.md").exists()


@pytest.mark.parametrize(("first", "other"), [
    (BASE, ["--only", "T1", "--parallel", "2"]),  # what runs, and how many cells in lockstep
    (CHECKPOINT, ["--seed", "3"]),  # the seed is the random policy's
    (BASE, ["--resize-images"]),  # resizing is for a checkpoint's images
])  # fmt: skip
def test_a_resume_with_the_same_outcome_settings_goes_on_and_the_report_names_both_commands(
    tmp_path: Path, first: list[str], other: list[str]
) -> None:
    out = tmp_path / "eval"
    finished_run(out, first)
    # a positive control for the refusals above: every trial is done, so the report is all that is written
    assert cli.main([*first, *other, "--out", str(out), "--resume"]) == 0
    kept = json.loads((out / cli.SETTINGS_FILE).read_text())
    assert kept["commands"] == ["vlacell eval first"], "a resume that runs nothing adds no command"
    assert (out / "report.md").is_file()


def test_a_directory_from_before_the_settings_file_resumes_with_a_warning(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "eval"
    finished_run(out, BASE)
    (out / cli.SETTINGS_FILE).unlink()
    assert cli.main([*BASE, "--out", str(out), "--resume"]) == 0
    assert "eval.json is missing" in capsys.readouterr().err
    kept = json.loads((out / cli.SETTINGS_FILE).read_text())  # from now on, these are checked
    assert kept["settings"]["time_limit_s"] == 30.0 and len(kept["commands"]) == 1


def test_a_checkpoint_is_kept_as_its_absolute_path_and_an_edited_suite_is_another_suite(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "ckpt").mkdir()
    parse = cli._parser().parse_args
    suite = load_suite("smoke")
    relative = cli.outcome_settings(parse(["--policy-path", "ckpt"]), suite)
    absolute = cli.outcome_settings(parse(["--policy-path", str(tmp_path / "ckpt")]), suite)
    assert relative == absolute and relative["policy"] == str((tmp_path / "ckpt").resolve())
    spec = yaml.safe_load((REPO / "docs/eval/t1-sample.yaml").read_text())
    (tmp_path / "a.yaml").write_text(yaml.safe_dump(spec))
    spec["time_limit_s"] = float(spec.get("time_limit_s", 40.0)) + 1.0
    (tmp_path / "b.yaml").write_text(yaml.safe_dump(spec))
    a, b = (cli.outcome_settings(parse([]), load_suite(str(tmp_path / n))) for n in ("a.yaml", "b.yaml"))
    assert cli.changed_settings(a, b) == ["trials_sha256"]
    assert cli.changed_settings(a, dict(a)) == [], "the same suite loaded twice is the same suite"
    # a key the old file lacks counts as changed, but for those added later, which it ran at their old value
    assert cli.changed_settings({}, a) == [k for k in cli.OUTCOME_KEYS if k != "merge_strategy"]


@pytest.mark.parametrize(("now", "refused"), [([], True), (["--lockstep-mode", "overlap"], False),
                                              (["--merge-strategy", "weighted_average"], True),
                                              (["--no-lockstep"], True)])  # fmt: skip
def test_a_settings_file_from_before_the_later_keys_ran_overlapping_lockstep_and_the_robots_merge(
    tmp_path: Path, now: list[str], refused: bool, capsys: pytest.CaptureFixture[str]
) -> None:
    """Written before --lockstep-mode and --merge-strategy existed: its trials ran the overlapping lockstep and
    the robot's default merge, so a resume must say so (the explicit default strategy is another setting)."""
    out = tmp_path / "eval"
    finished_run(out, [*BASE, "--lockstep-mode", "overlap"])
    kept = json.loads((out / cli.SETTINGS_FILE).read_text())
    for key in cli.LATER_KEYS:
        del kept["settings"][key]
    (out / cli.SETTINGS_FILE).write_text(json.dumps(kept))
    argv = [*BASE, *(now if now[:1] != ["--merge-strategy"] else [*now, "--lockstep-mode", "overlap"])]
    assert cli.main([*argv, "--out", str(out), "--resume"]) == (2 if refused else 0)
    err = capsys.readouterr().err
    assert ("would mix two runs" in err) is refused, err


def test_a_settings_file_from_before_the_later_keys_paced_to_wall_time_resumes_paced(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Paced to wall time, an old directory had no lockstep mode at all: the same command goes on."""
    out = tmp_path / "eval"
    paced = [*BASE, "--no-lockstep"]
    finished_run(out, paced)
    kept = json.loads((out / cli.SETTINGS_FILE).read_text())
    for key in cli.LATER_KEYS:
        del kept["settings"][key]
    (out / cli.SETTINGS_FILE).write_text(json.dumps(kept))
    assert cli.main([*paced, "--out", str(out), "--resume"]) == 0, capsys.readouterr().err


def test_an_unreadable_settings_file_is_refused_with_the_reason(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "eval"
    finished_run(out, BASE)
    (out / cli.SETTINGS_FILE).write_text('{"settings": {"suite": "sm')  # torn mid-write
    assert cli.main([*BASE, "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err
    assert "eval.json is unreadable" in err and "Traceback" not in err, err
    for bad in ("[]", '{"settings": []}', '{"settings": {}, "commands": "vlacell eval"}'):
        (out / cli.SETTINGS_FILE).write_text(bad)
        assert cli.main([*BASE, "--out", str(out), "--resume"]) == 2
        err = capsys.readouterr().err
        assert "eval.json is unreadable" in err and "Traceback" not in err, (bad, err)
