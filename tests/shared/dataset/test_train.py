"""An exported dataset trains with LeRobot's own trainer (``lerobot-train``), offline.

A tiny ACT (ResNet-18 from scratch, one transformer layer each way, 64x64 images) runs 3 optimiser steps on
two exported episodes and writes a checkpoint; the logged losses must be finite.
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.shared.dataset.test_export import opener, standard
from vlacell.dataset.export import plan_export, write_export
from vlacell.dataset.features import DatasetSpec

LEROBOT_TRAIN = Path(sys.executable).parent / "lerobot-train"
STEPS = 3


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_lerobot_trains_a_tiny_policy_on_an_export(tmp_path: Path) -> None:
    spec = DatasetSpec()
    episodes = [
        ("a.mcap", opener(standard(20, size=(64, 64), episode_id="a"))),
        ("b.mcap", opener(standard(16, size=(64, 64), episode_id="b", motion=0.02))),
    ]
    dataset = tmp_path / "dataset"
    summary = write_export(plan_export(episodes, spec), dataset, spec)
    assert summary.frames == 36 and summary.errors == []

    out = tmp_path / "train"
    argv = [
        str(LEROBOT_TRAIN),
        "--dataset.repo_id=local/dataset",
        f"--dataset.root={dataset}",
        "--policy.type=act",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--policy.pretrained_backbone_weights=null",
        "--policy.dim_model=32",
        "--policy.n_heads=2",
        "--policy.dim_feedforward=64",
        "--policy.n_encoder_layers=1",
        "--policy.n_decoder_layers=1",
        "--policy.n_vae_encoder_layers=1",
        "--policy.latent_dim=8",
        "--policy.chunk_size=5",
        "--policy.n_action_steps=5",
        f"--steps={STEPS}",
        "--batch_size=2",
        "--num_workers=0",
        "--log_freq=1",
        f"--save_freq={STEPS}",
        "--wandb.enable=false",
        f"--output_dir={out}",
    ]
    env = {
        **os.environ,
        "HF_HUB_OFFLINE": "1",
        "WANDB_MODE": "disabled",
        "HF_LEROBOT_HOME": str(tmp_path / "lerobot-home"),
        "SVT_LOG": "1",
    }
    run = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=280)
    log = run.stdout + run.stderr
    assert run.returncode == 0, log[-4000:]
    assert "End of training" in log

    losses = [float(v) for v in re.findall(r"\bloss:([-+0-9.eE]+|nan|inf)", log)]
    assert len(losses) == STEPS, log[-4000:]
    assert all(math.isfinite(v) for v in losses), losses

    model = out / "checkpoints" / f"{STEPS:06d}" / "pretrained_model"
    assert (model / "model.safetensors").stat().st_size > 0
    config = json.loads((model / "config.json").read_text())
    assert config["input_features"]["observation.images.camera3"]["shape"] == [3, 64, 64]
    assert config["input_features"]["observation.state"]["shape"] == [7]
    assert config["output_features"]["action"]["shape"] == [7]
