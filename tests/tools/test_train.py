"""``vlacell train``: the lerobot-train command it builds (offline, no backbone download, the size presets,
resume), the conventions it copies into every checkpoint, and the arguments it refuses. Nothing trains here:
the loop test (tests/tools/test_learning_loop.py) runs lerobot-train for real."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from vlacell.contracts.conventions import CONVENTIONS_FILE, Conventions, write_conventions
from vlacell.contracts.reference import ActionMapping
from vlacell.tools import train


def dataset(tmp_path: Path) -> Path:
    root = tmp_path / "ds"
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text("{}")
    write_conventions(root / "meta", Conventions(action_mapping=ActionMapping(linear_scale_mps=0.15)))
    return root


def test_the_command_is_offline_from_scratch_and_sized(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ds = dataset(tmp_path)
    status = train.main(["--dataset", str(ds), "--out", str(tmp_path / "run"), "--steps", "500",
                         "--save-every", "100", "--device", "cpu", "--print-only"])  # fmt: skip
    assert status == 0
    line = capsys.readouterr().out.strip()
    for part in (f"--dataset.root={ds.resolve()}", "--policy.type=act", "--policy.device=cpu",
                 "--policy.push_to_hub=false", "--policy.pretrained_backbone_weights=null", "--steps=500",
                 "--save_freq=100", "--wandb.enable=false", "--policy.dim_model=256", "--policy.use_vae=false",
                 "--policy.optimizer_lr_backbone=1e-4", "--policy.chunk_size=20", "--policy.n_action_steps=20",
                 "--dataset.video_backend="):  # fmt: skip
        assert part in line, part
    assert line.split()[0].endswith("lerobot-train")


def test_extra_arguments_win_and_resume_goes_on_from_the_last_checkpoint(tmp_path: Path) -> None:
    args = train._parser().parse_args(["--dataset", "x", "--out", str(tmp_path), "--", "--steps=7"])
    argv = train.train_argv(args, "cpu", "pyav")
    assert argv[-1] == "--steps=7" and argv.index("--steps=7") > argv.index("--steps=20000")
    resumed = train.train_argv(
        train._parser().parse_args(["--out", str(tmp_path), "--resume"]), "cpu", "pyav"
    )
    assert resumed[1:] == [f"--config_path={tmp_path / 'checkpoints/last/pretrained_model/train_config.json'}",
                           "--resume=true"]  # fmt: skip
    on = train.train_argv(
        train._parser().parse_args(["--out", str(tmp_path), "--resume", "--steps", "9000"]), "cpu", "pyav"
    )
    assert on[1:] == [*resumed[1:], "--steps=9000"], "a finished run trains on to --steps in all"


def finished_run(tmp_path: Path, step: int) -> Path:
    """An ``--out`` as lerobot-train leaves it at ``step``: the last checkpoint's config and training step."""
    ds = dataset(tmp_path)
    last = tmp_path / "run" / "checkpoints" / "last"
    (last / "pretrained_model").mkdir(parents=True)
    (last / "training_state").mkdir()
    (last / "pretrained_model" / "train_config.json").write_text(json.dumps({"dataset": {"root": str(ds)}}))
    (last / "training_state" / "training_step.json").write_text(json.dumps({"step": step}))
    return tmp_path / "run"


@pytest.mark.parametrize(("steps", "code"), [("7000", 2), ("6999", 2), ("7001", 0), (None, 0)])
def test_training_on_needs_more_steps_than_the_run_has(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], steps: str | None, code: int
) -> None:
    out = finished_run(tmp_path, 7000)
    assert train.last_step(out) == 7000 and train.last_step(tmp_path / "none") is None
    argv = ["--out", str(out), "--resume", "--print-only", *(["--steps", steps] if steps else [])]
    assert train.main(argv) == code
    captured = capsys.readouterr()
    if code:
        assert "is at step 7000 already: --steps more than 7000" in captured.err
    else:
        assert "--resume=true" in captured.out and ((f"--steps={steps}" in captured.out) == bool(steps))


def test_every_checkpoint_gets_the_dataset_s_conventions_once(tmp_path: Path) -> None:
    ds = dataset(tmp_path)
    out = tmp_path / "run"
    for step in ("000100", "000200"):
        (out / "checkpoints" / step / "pretrained_model").mkdir(parents=True)
    stamped = train.stamp_checkpoints(out, ds / "meta" / CONVENTIONS_FILE)
    assert [p.parent.name for p in stamped] == ["000100", "000200"]
    copied = json.loads((out / "checkpoints/000200/pretrained_model" / CONVENTIONS_FILE).read_text())
    assert copied["action_mapping"]["linear_scale_mps"] == 0.15
    assert train.stamp_checkpoints(out, ds / "meta" / CONVENTIONS_FILE) == []  # never overwritten


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--dataset", "/nowhere"], "must be an exported LeRobot dataset"),
        (["--resume"], "nothing to resume"),
        (["--policy", "smolvla", "--dataset", "{ds}"], "SmolVLA needs --vlm-path"),
        (["--dataset", "{ds}", "--out", "{ds}/.."], "holds a run already"),
    ],
    ids=["no-dataset", "nothing-to-resume", "smolvla-without-vlm", "out-taken"],
)
def test_bad_arguments_are_refused_with_the_reason(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    ds = dataset(tmp_path)
    (tmp_path / "checkpoints").mkdir()
    argv = [a.format(ds=ds) for a in argv]
    if "--out" not in argv:
        argv += ["--out", str(tmp_path / "new")]
    assert train.main(argv) == 2
    assert message in capsys.readouterr().err


def test_the_smolvla_command_points_at_the_local_vlm_and_its_image_size(tmp_path: Path) -> None:
    vlm = tmp_path / "vlm"
    vlm.mkdir()
    (vlm / "config.json").write_text(json.dumps({"vision_config": {"image_size": 96}}))
    args = train._parser().parse_args(
        ["--dataset", "x", "--out", "o", "--policy", "smolvla", "--vlm-path", str(vlm)]
    )
    argv = train.train_argv(args, "cpu", "pyav")
    assert f"--policy.vlm_model_name={vlm.resolve()}" in argv
    assert "--policy.resize_imgs_with_padding=[96,96]" in argv and "--policy.load_vlm_weights=false" in argv


CHILD = """
import os, pathlib, signal, sys, time
out = pathlib.Path(sys.argv[1])
def stop(signum, frame):
    (out / f"stopped-{signal.Signals(signum).name}").write_text("")
    sys.exit(0)
signal.signal(signal.SIGINT, stop)
signal.signal(signal.SIGTERM, stop)
(out / "pid").write_text(str(os.getpid()))
while True:
    time.sleep(0.05)
"""
WRAPPER = """
import os, sys
from vlacell.tools.stopping import stop_like_ctrl_c
from vlacell.tools.train import run_until_stopped
stop_like_ctrl_c()
sys.exit(run_until_stopped([sys.executable, "-c", sys.argv[1], sys.argv[2]], dict(os.environ), grace_s=10))
"""


def start_wrapper(tmp_path: Path) -> tuple[subprocess.Popen[bytes], int]:
    """The wrapper (as ``vlacell train`` runs lerobot-train) started as a shell's background job: SIGINT ignored."""
    ignore = lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)  # noqa: E731
    wrapper = subprocess.Popen([sys.executable, "-c", WRAPPER, CHILD, str(tmp_path)], preexec_fn=ignore)
    deadline = time.monotonic() + 60
    while not (tmp_path / "pid").is_file() or not (tmp_path / "pid").read_text():
        assert wrapper.poll() is None and time.monotonic() < deadline, "the child did not start"
        time.sleep(0.05)
    return wrapper, int((tmp_path / "pid").read_text())


def gone(pid: int, within_s: float = 10.0) -> bool:
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except FileNotFoundError:
            return True
        if state == "Z":  # exited; its new parent has not reaped it yet
            return True
        time.sleep(0.05)
    return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads the child's state from Linux's /proc")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP])
def test_stopping_the_wrapper_stops_lerobot_train_first(tmp_path: Path, sig: signal.Signals) -> None:
    wrapper, child = start_wrapper(tmp_path)
    assert not gone(child, within_s=0.5), "positive control: the child runs until asked"
    wrapper.send_signal(sig)
    assert wrapper.wait(timeout=30) == 130
    assert (tmp_path / "stopped-SIGINT").is_file(), "the child was asked to stop (as Ctrl-C would)"
    assert gone(child)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux-only")
def test_lerobot_train_never_outlives_a_killed_wrapper(tmp_path: Path) -> None:
    wrapper, child = start_wrapper(tmp_path)
    wrapper.kill()
    wrapper.wait(timeout=30)
    assert gone(child), "orphaned"
    assert (tmp_path / "stopped-SIGTERM").is_file(), "the parent-death signal reached it"
