"""The evaluation cell's launch plan, built from the options (no processes started)."""

from __future__ import annotations

from pathlib import Path

import pytest

from vlacell.tools.evaluation import cli
from vlacell.tools.evaluation.plan import load_suite
from vlacell.tools.evaluation.runner import EvalOptions, cell_plan


def test_the_chunk_request_threshold_reaches_the_robot_and_is_left_out_by_default(tmp_path: Path) -> None:
    suite = load_suite("smoke")
    default = cell_plan(EvalOptions(suite=suite, out=tmp_path), 0)
    assert "--chunk-request-threshold" not in default.extra_args["robot"], "the robot's own default"
    eager = cell_plan(EvalOptions(suite=suite, out=tmp_path, chunk_request_threshold=0.9), 0)
    robot = list(eager.extra_args["robot"])
    assert robot[robot.index("--chunk-request-threshold") + 1] == "0.9"
    assert eager.lockstep and default.lockstep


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
