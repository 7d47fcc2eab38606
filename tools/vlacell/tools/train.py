"""``vlacell train``: train a policy on an exported dataset with LeRobot's own ``lerobot-train``, offline.

    vlacell train --dataset datasets/demos --out runs/act --policy act --steps 20000 --save-every 2000
    vlacell train --out runs/act --resume                          # after Ctrl-C or a crash: from the last checkpoint
    vlacell train --out runs/act --resume --steps 30000            # train a finished run on, to 30000 steps in all
    vlacell train --dataset datasets/demos --out runs/act --print-only    # just the lerobot-train line

This is a convenience, not a training loop: it builds the ``lerobot-train`` command line (printed first, so it
can be run by hand), runs it with the network off (``HF_HUB_OFFLINE=1``, no Weights & Biases, no backbone
download: ACT's ResNet starts from scratch, since torchvision's weights cannot be fetched offline), on ``auto``
device (CUDA if present, else CPU), with a checkpoint every ``--save-every`` steps, and reads the dataset's
video with a backend that works here (``pyav`` when ``torchcodec`` cannot load FFmpeg). Extra arguments after
``--`` go to ``lerobot-train`` unchanged (they win).

Every checkpoint (``OUT/checkpoints/<step>/pretrained_model``) gets the dataset's
``vlacell_conventions.json`` (action scale, frame, state convention, cameras) as it appears, so the policy
service, ``vlacell up`` and ``vlacell eval`` read what the actions mean from the checkpoint itself.

Sizes (``--size``): ``tiny`` (CI smoke: a few thousand parameters of transformer), ``cpu`` (what this project
trains on a 2-core machine: ACT with a 256-wide transformer, no VAE, the backbone at the transformer's learning
rate because it starts from scratch), ``default`` (LeRobot's own defaults). SmolVLA needs ``--vlm-path``: a local
SmolVLM directory (config + tokenizer, no weights downloaded), e.g. one made by ``vlacell train --make-vlm DIR``.

Ctrl-C, SIGTERM or SIGHUP stop lerobot-train too (SIGINT, then a kill after 30 s), and lerobot-train never
outlives this process (it gets SIGTERM when this one dies, even by SIGKILL); ``--resume`` goes on from the last
checkpoint. Exit status: lerobot-train's (0 when it finished), 2 for bad arguments, 130 when stopped.
"""

from __future__ import annotations

import argparse
import os
import shlex
import shutil
import signal
import subprocess
import sys
import threading
from collections.abc import Sequence
from pathlib import Path

from vlacell.contracts.conventions import CONVENTIONS_FILE
from vlacell.core.lifecycle import parent_death_preexec
from vlacell.tools.cli import say
from vlacell.tools.stopping import stop_like_ctrl_c

#: ``--size`` presets per policy: lerobot-train arguments
SIZES: dict[str, dict[str, list[str]]] = {
    "act": {
        "tiny": ["--policy.dim_model=32", "--policy.n_heads=2", "--policy.dim_feedforward=64",
                 "--policy.n_encoder_layers=1", "--policy.n_decoder_layers=1", "--policy.n_vae_encoder_layers=1",
                 "--policy.latent_dim=8"],
        "cpu": ["--policy.dim_model=256", "--policy.n_heads=8", "--policy.dim_feedforward=1024",
                "--policy.n_encoder_layers=2", "--policy.n_decoder_layers=1", "--policy.use_vae=false",
                "--policy.optimizer_lr=1e-4", "--policy.optimizer_lr_backbone=1e-4"],
        "default": [],
    },
    "smolvla": {
        "tiny": ["--policy.num_vlm_layers=1", "--policy.num_expert_layers=1", "--policy.expert_width_multiplier=0.5",
                 "--policy.num_steps=2", "--policy.load_vlm_weights=false", "--policy.freeze_vision_encoder=false",
                 "--policy.train_expert_only=false"],
        "cpu": ["--policy.num_vlm_layers=2", "--policy.num_expert_layers=2", "--policy.num_steps=4",
                "--policy.load_vlm_weights=false", "--policy.freeze_vision_encoder=false",
                "--policy.train_expert_only=false"],
        "default": [],
    },
}  # fmt: skip
#: where lerobot-train keeps each checkpoint's policy
CHECKPOINTS = "checkpoints"
DEFAULT_STEPS = 20_000


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="vlacell train", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    parser.add_argument("--dataset", type=Path, help="an exported LeRobot dataset (vlacell export --to DIR)")
    parser.add_argument("--out", type=Path, required=True, help="lerobot-train's output directory")
    parser.add_argument("--policy", choices=tuple(SIZES), default="act")
    parser.add_argument("--size", choices=("tiny", "cpu", "default"), default="cpu")
    parser.add_argument("--steps", type=int,
                        help=f"steps in all (default {DEFAULT_STEPS}; with --resume: the run's own, or more to "
                             "train it on)")  # fmt: skip
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--save-every", type=int, default=2_000, help="checkpoint every this many steps")
    parser.add_argument(
        "--chunk", type=int, default=20, help="actions per chunk (chunk_size = n_action_steps)"
    )
    parser.add_argument("--device", choices=("auto", "cpu", "cuda", "mps"), default="auto")
    parser.add_argument("--workers", type=int, default=2, help="dataloader workers")
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument(
        "--vlm-path", type=Path, help="SmolVLA: a local SmolVLM directory (config + tokenizer)"
    )
    parser.add_argument(
        "--make-vlm", type=Path, metavar="DIR", help="write a small local SmolVLM to DIR and exit"
    )
    parser.add_argument("--resume", action="store_true", help="go on from OUT's last checkpoint")
    parser.add_argument(
        "--print-only", action="store_true", help="print the lerobot-train command, run nothing"
    )
    parser.add_argument("extra", nargs="*", help="after --: more lerobot-train arguments (they win)")
    return parser


def resolve_device(requested: str) -> str:
    """``auto``: cuda, then mps, then cpu."""
    if requested != "auto":
        return requested
    import torch

    if torch.cuda.is_available():
        return "cuda"
    return "mps" if torch.backends.mps.is_available() else "cpu"


def lerobot_train() -> str:
    """The ``lerobot-train`` next to this interpreter (the venv's), else the one on ``PATH``."""
    beside = Path(sys.executable).parent / "lerobot-train"
    return str(beside) if beside.exists() else (shutil.which("lerobot-train") or "lerobot-train")


def train_argv(args: argparse.Namespace, device: str, video_backend: str) -> list[str]:
    """The whole ``lerobot-train`` command line for ``args``."""
    if args.resume:
        config = args.out / CHECKPOINTS / "last" / "pretrained_model" / "train_config.json"
        steps = [f"--steps={args.steps}"] if args.steps is not None else []
        return [lerobot_train(), f"--config_path={config}", "--resume=true", *steps, *args.extra]
    dataset = args.dataset.resolve()
    argv = [
        lerobot_train(),
        f"--dataset.repo_id=local/{dataset.name}",
        f"--dataset.root={dataset}",
        f"--dataset.video_backend={video_backend}",
        f"--policy.type={args.policy}",
        f"--policy.device={device}",
        "--policy.push_to_hub=false",
        f"--policy.chunk_size={args.chunk}",
        f"--policy.n_action_steps={args.chunk}",
        *SIZES[args.policy][args.size],
        f"--output_dir={args.out.resolve()}",
        f"--steps={args.steps or DEFAULT_STEPS}",
        f"--batch_size={args.batch_size}",
        f"--save_freq={args.save_every}",
        f"--log_freq={max(1, min(100, args.save_every // 10))}",
        f"--num_workers={args.workers}",
        f"--seed={args.seed}",
        "--wandb.enable=false",
    ]
    if args.policy == "act":
        argv.append("--policy.pretrained_backbone_weights=null")
    else:
        size = _vlm_image_size(args.vlm_path)
        argv += [f"--policy.vlm_model_name={args.vlm_path.resolve()}",
                 f"--policy.resize_imgs_with_padding=[{size},{size}]"]  # fmt: skip
    return argv + list(args.extra)


def _vlm_image_size(vlm: Path) -> int:
    """The vision tower's input size (px) of a local SmolVLM directory (512 if its config does not say)."""
    import json

    try:
        return int(json.loads((vlm / "config.json").read_text())["vision_config"]["image_size"])
    except (OSError, ValueError, KeyError, TypeError):
        return 512


#: after Ctrl-C / SIGTERM, how long lerobot-train may take to stop on its SIGINT before it is killed (s)
STOP_GRACE_S = 30.0


def run_until_stopped(command: Sequence[str], env: dict[str, str], grace_s: float = STOP_GRACE_S) -> int:
    """Run ``command`` to its end; its exit status. The child is bound to this process: it gets SIGTERM when this
    process dies, however (Linux's parent-death signal), and a ``KeyboardInterrupt`` here (Ctrl-C; SIGTERM after
    :func:`~vlacell.tools.stopping.stop_like_ctrl_c`) sends it SIGINT, waits ``grace_s`` for it to stop, kills it
    after that, and returns 130. Main thread only (the interrupt is raised there)."""
    child = subprocess.Popen(list(command), env=env, preexec_fn=parent_death_preexec())
    try:
        return child.wait()
    except KeyboardInterrupt:
        if child.poll() is None:
            child.send_signal(signal.SIGINT)
        try:
            child.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
        return 130


def stamp_checkpoints(out: Path, conventions: Path) -> list[Path]:
    """Copy ``conventions`` into every checkpoint under ``out`` that lacks it; returns those stamped."""
    stamped = []
    for model in sorted((out / CHECKPOINTS).glob("*/pretrained_model")):
        target = model / CONVENTIONS_FILE
        if model.is_dir() and not target.exists():
            shutil.copyfile(conventions, target)
            stamped.append(model)
    return stamped


def last_step(out: Path) -> int | None:
    """The step of the last checkpoint of a run in ``out`` (lerobot-train's ``training_step.json``), or None."""
    import json

    state = out / CHECKPOINTS / "last" / "training_state" / "training_step.json"
    try:
        step = json.loads(state.read_text()).get("step")
    except (OSError, ValueError, AttributeError):
        return None
    return step if isinstance(step, int) else None


def _dataset_of(out: Path) -> Path | None:
    """The dataset root a run in ``out`` trains on (its last checkpoint's train_config.json)."""
    import json

    config = out / CHECKPOINTS / "last" / "pretrained_model" / "train_config.json"
    try:
        root = json.loads(config.read_text()).get("dataset", {}).get("root")
    except (OSError, ValueError):
        return None
    return Path(root) if root else None


def main(argv: Sequence[str] | None = None) -> int:
    """See the module docstring."""
    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    os.environ["HF_HUB_OFFLINE"] = "1"  # before huggingface_hub is imported
    os.environ.setdefault("WANDB_MODE", "disabled")
    if args.make_vlm is not None:
        from vlacell.policy.localvlm import SMALL_SMOLVLM, write_local_vlm

        say(f"local SmolVLM written to {write_local_vlm(args.make_vlm, SMALL_SMOLVLM)}")
        return 0
    if args.resume:
        dataset = _dataset_of(args.out)
        if dataset is None:
            say(f"vlacell train: nothing to resume in {args.out} (no checkpoints/last)", err=True)
            return 2
        reached = last_step(args.out)
        if args.steps is not None and reached is not None and args.steps <= reached:
            say(f"vlacell train: the run in {args.out} is at step {reached} already: --steps more than {reached} "
                "trains it on", err=True)  # fmt: skip
            return 2
    else:
        if args.dataset is None or not (args.dataset / "meta" / "info.json").is_file():
            say(f"vlacell train: --dataset must be an exported LeRobot dataset (no {args.dataset}/meta/info.json)",
                err=True)  # fmt: skip
            return 2
        if args.policy == "smolvla" and args.vlm_path is None:
            say(
                "vlacell train: SmolVLA needs --vlm-path (a local SmolVLM; vlacell train --make-vlm DIR)",
                err=True,
            )
            return 2
        if (args.out / CHECKPOINTS).exists():
            say(f"vlacell train: {args.out} holds a run already: --resume, or another --out", err=True)
            return 2
        dataset = args.dataset
    from vlacell.dataset.export import video_backend

    command = train_argv(args, resolve_device(args.device), video_backend())
    say(shlex.join(command))
    if args.print_only:
        return 0
    conventions = dataset.resolve() / "meta" / CONVENTIONS_FILE
    if not conventions.is_file():
        say(
            f"warning: {conventions} is missing: the checkpoints will not say what their actions mean",
            err=True,
        )
    done = threading.Event()

    def stamp_while_training() -> None:
        while not done.wait(5.0):
            if conventions.is_file():
                stamp_checkpoints(args.out, conventions)

    watcher = threading.Thread(target=stamp_while_training, name="stamp-checkpoints", daemon=True)
    watcher.start()
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "SVT_LOG": "1"}
    stop_like_ctrl_c()  # SIGTERM / SIGHUP / a background job's SIGINT: lerobot-train is stopped, not orphaned
    try:
        status = run_until_stopped(command, env)
    finally:
        done.set()
        watcher.join()
    if conventions.is_file():
        stamp_checkpoints(args.out, conventions)
    say(f"lerobot-train exited with {status}; checkpoints in {args.out / CHECKPOINTS}")
    return status
