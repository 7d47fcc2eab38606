"""Chunk latency of SmolVLA at the released size through the ``lerobot`` policy runner (nothing downloaded).

Builds SmolVLA with random weights at the real dimensions (a SmolVLM2-500M-Video-Instruct config written
locally: SigLIP 512 px / patch 16 with 12 layers, the first 16 of SmolLM2's 32 layers, a 0.75-wide action
expert; 450,046,176 parameters), saves it as a LeRobot checkpoint in a temporary directory, then for each
backbone dtype loads it through :class:`vlacell.policy.runners.lerobot.LeRobotRunner` exactly as the service
does and times ``infer`` (three 512x512 uint8 images + 7 floats -> one 50-action chunk: preprocessing,
tokenising, 10 flow-matching steps, postprocessing) over ``--runs`` calls after ``--warmup`` calls.

Run from the repository root::

    .venv/bin/python benchmarks/policy_gpu.py                            # cuda if available, 50 runs
    .venv/bin/python benchmarks/policy_gpu.py --device cpu --runs 3 --threads 2   # this 2-core CPU, ~3 min
    .venv/bin/python benchmarks/policy_gpu.py --size tiny --runs 50      # the tests' tiny SmolVLA

Prints a Markdown table (p50 / p99 nearest-rank; with few runs p99 is the maximum) and the command. Needs
about 2 GB of disk in the temporary directory and 4-5 GB of memory for the full size.
"""

from __future__ import annotations

import os

os.environ["HF_HUB_OFFLINE"] = "1"

import argparse
import json
import math
import platform
import resource
import shlex
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from tests.services.policy.constants import TASK  # noqa: E402
from tests.services.policy.tiny_models import (  # noqa: E402
    CAMERA_KEYS,
    TINY_IMAGE_SHAPE,
    build_full_smolvla,
    build_tiny_smolvla,
)
from vlacell.policy.runners.base import PolicyInput  # noqa: E402
from vlacell.policy.runners.lerobot import LeRobotConfig, LeRobotRunner, resolve_device  # noqa: E402


def percentile(values: list[float], q: float) -> float:
    """Nearest-rank percentile (q in [0, 100])."""
    ordered = sorted(values)
    return ordered[max(0, math.ceil(q / 100 * len(ordered)) - 1)]


def observation(height: int, width: int) -> PolicyInput:
    """Three random uint8 RGB images and a random state."""
    rng = np.random.default_rng(0)
    images = {key: rng.integers(0, 256, (height, width, 3), dtype=np.uint8) for key in CAMERA_KEYS}
    return PolicyInput(images=images, state=rng.standard_normal(7).astype(np.float32), task=TASK, stamp_ns=0)


def measure(path: Path, args: argparse.Namespace, dtype: str, obs: PolicyInput) -> dict[str, Any]:
    """Load the checkpoint with ``dtype`` for the VLM backbone and time ``args.runs`` chunks."""
    if torch.cuda.is_available():
        torch.cuda.reset_peak_memory_stats()
    config = LeRobotConfig(
        policy_path=path, device=args.device, vlm_dtype=dtype, seed=0, warmup=True, threads=args.threads
    )
    runner = LeRobotRunner(config)
    started = time.perf_counter()
    runner.load()
    load_s = time.perf_counter() - started
    for _ in range(args.warmup):
        runner.infer(obs)
    times_ms = []
    chunk = None
    for _ in range(args.runs):
        started = time.perf_counter()
        chunk = runner.infer(obs).actions
        times_ms.append((time.perf_counter() - started) * 1000.0)
    info = runner.info()
    on_cuda = info["device"] == "cuda"
    peak = torch.cuda.max_memory_allocated() / 2**30 if on_cuda else None
    runner.close()
    assert chunk is not None and np.all(np.isfinite(chunk))
    return {
        "dtype": dtype,
        "device": info["device"],
        "runs": len(times_ms),
        "p50_ms": percentile(times_ms, 50),
        "p99_ms": percentile(times_ms, 99),
        "mean_ms": sum(times_ms) / len(times_ms),
        "min_ms": min(times_ms),
        "max_ms": max(times_ms),
        "chunk": list(chunk.shape),
        "load_s": load_s,
        "warmup_ms": info["warmup_ms"],
        "parameters": info["parameters"],
        "gpu_peak_gib": peak,
        "times_ms": times_ms,
    }


def table(rows: list[dict[str, Any]]) -> str:
    """The results as a Markdown table."""
    lines = [
        "| VLM backbone | device | runs | p50 ms | p99 ms | mean ms | min ms | max ms | ms / action | load s | "
        "first call ms | GPU peak GiB |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        peak = f"{r['gpu_peak_gib']:.2f}" if r["gpu_peak_gib"] is not None else "-"
        lines.append(
            f"| {r['dtype']} | {r['device']} | {r['runs']} | {r['p50_ms']:.1f} | {r['p99_ms']:.1f} | "
            f"{r['mean_ms']:.1f} | {r['min_ms']:.1f} | {r['max_ms']:.1f} | {r['p50_ms'] / r['chunk'][0]:.2f} | "
            f"{r['load_s']:.1f} | {r['warmup_ms']:.0f} | {peak} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0] if __doc__ else None)
    parser.add_argument("--device", choices=["auto", "cuda", "mps", "cpu"], default="auto")
    parser.add_argument("--runs", type=int, default=50, help="timed chunks per dtype")
    parser.add_argument("--warmup", type=int, default=2, help="untimed chunks after the load's own warm-up")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    parser.add_argument("--dtypes", default="float32,bfloat16", help="VLM backbone dtypes, comma-separated")
    parser.add_argument("--size", choices=["full", "tiny"], default="full")
    parser.add_argument("--image-px", type=int, default=512, help="camera image side (full size)")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = parser.parse_args(argv)
    args.device = resolve_device(args.device)
    command = shlex.join(
        [".venv/bin/python", "benchmarks/policy_gpu.py", *(sys.argv[1:] if argv is None else argv)]
    )
    rows = []
    with tempfile.TemporaryDirectory(prefix="policy-bench-") as tmp:
        started = time.perf_counter()
        if args.size == "full":
            checkpoint = build_full_smolvla(Path(tmp) / "smolvla", image_px=args.image_px)
            obs = observation(args.image_px, args.image_px)
        else:
            checkpoint = build_tiny_smolvla(Path(tmp) / "smolvla")
            obs = observation(TINY_IMAGE_SHAPE[1], TINY_IMAGE_SHAPE[2])
        del checkpoint.policy  # free the builder's copy before loading
        build_s = time.perf_counter() - started
        for dtype in args.dtypes.split(","):
            rows.append(measure(checkpoint.path, args, dtype, obs))
            print(f"{dtype}: p50 {rows[-1]['p50_ms']:.1f} ms", file=sys.stderr, flush=True)
    name = (
        torch.cuda.get_device_name() if args.device == "cuda" else platform.processor() or platform.machine()
    )
    print(f"## SmolVLA chunk latency ({args.size} size, {rows[0]['parameters']:,} parameters)\n")
    print(f"- command: `{command}`")
    print(
        f"- device: {args.device} ({name}); torch {torch.__version__}; CPU threads {torch.get_num_threads()}"
    )
    print(f"- input: 3 x {obs.images[CAMERA_KEYS[0]].shape} uint8 + 7 floats; chunk {rows[0]['chunk']}")
    rss_gib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    print(f"- checkpoint built and saved in {build_s:.1f} s; peak RSS {rss_gib:.2f} GiB\n")
    print(table(rows))
    if args.json is not None:
        args.json.write_text(json.dumps({"command": command, "device_name": name, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
