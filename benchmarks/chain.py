"""Capture -> first motor command through the whole cell, stage by stage, read from the recordings.

Runs ``vlacell demo --episodes N --no-export`` (README command (a)'s job: the secure cell, scripted expert) as a
subprocess per variant and round, interleaved, then ``vlacell mcap latency --json`` on every recording, and pools
the chunks of each variant. Variants:

- ``sets on arrival (shipped)``: the camera service publishes a frame set as soon as every required camera has
  a new frame (``frame_set_timing=arrival``); the policy waits (at most ``fresh_frame_wait_ms``) for the next
  frame set after a chunk request when the newest is older than ``fresh_frame_age_ms``;
- ``sets on the tick (baseline)``: ``VLACELL_CAMERA_FRAME_SET_TIMING=tick``, frame sets on the camera service's
  own 30 Hz schedule, the behaviour before.

(The previous comparison, the policy's fresh-frame wait against ``VLACELL_POLICY_FRESH_FRAME_WAIT_MS=0``, is in
BENCHMARKS.md with its own variants.)

Run from the repository root on an otherwise idle machine::

    .venv/bin/python benchmarks/chain.py                     # 2 rounds x 3 episodes per variant
    .venv/bin/python benchmarks/chain.py --rounds 1 --episodes 2
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vlacell.tools.latency import DETAIL_STAGES, LABELS, STAGES, ChunkChain, ordered_stages, percentile

VARIANTS: dict[str, dict[str, str]] = {
    "sets on arrival (shipped)": {},
    "sets on the tick (baseline)": {"VLACELL_CAMERA_FRAME_SET_TIMING": "tick"},
}


def run(out: Path, episodes: int, seed: int, env_extra: dict[str, str]) -> dict[str, Any]:
    """One demo; every recording's chains and the episodes' outcomes."""
    vlacell = [sys.executable, "-m", "vlacell.tools.cli"]
    demo = subprocess.run([*vlacell, "demo", "--episodes", str(episodes), "--seed", str(seed), "--out", str(out),
                           "--no-export", "--log-level", "WARNING"],
                          env={**os.environ, **env_extra}, capture_output=True, text=True, check=False)  # fmt: skip
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}
    chains: list[dict[str, Any]] = []
    per_episode: list[float] = []
    for path in sorted((out / "recordings").glob("*.mcap")):
        latency = subprocess.run([*vlacell, "mcap", "latency", str(path), "--json"], capture_output=True,
                                 text=True, check=False)  # fmt: skip
        if latency.returncode == 0:
            report = json.loads(latency.stdout)
            chains += report["chains"]
            per_episode.append(report["stages_ms"]["total"]["p50"])
    outcomes = [e["outcome"] for e in summary.get("episodes", [])]
    return {"code": demo.returncode, "chains": chains, "per_episode_p50": per_episode, "outcomes": outcomes}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--episodes", type=int, default=3)
    args = parser.parse_args()
    print(f"# {' '.join(shlex.quote(a) for a in sys.argv)}")
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python "
          f"{platform.python_version()}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")  # fmt: skip
    results: dict[str, list[dict[str, Any]]] = {v: [] for v in VARIANTS}
    with tempfile.TemporaryDirectory(prefix="vlacell-chain-") as tmp:
        for r in range(args.rounds):
            for i, (variant, env) in enumerate(VARIANTS.items()):  # interleaved; the same scenario seeds
                results[variant].append(run(Path(tmp) / f"r{r}v{i}", args.episodes, 100 * r, env))
    print(f"\n## capture -> first step applied, {args.rounds} rounds x {args.episodes} episodes per variant "
          "(chunks pooled)")  # fmt: skip
    print("| variant | episodes ok | chunks | lost first step | " + " | ".join(f"{s} p50 / p90 ms" for s in STAGES)
          + " | per-episode p50 totals ms |")  # fmt: skip
    print("|---|---|---|---|" + "---|" * len(STAGES) + "---|")
    medians: dict[str, float] = {}
    for variant, runs in results.items():
        followed = [ChunkChain(**c) for r in runs for c in r["chains"]]
        chains = [c.stages_ms for c in followed]
        ok = sum(o == "success" for r in runs for o in r["outcomes"])
        total = sum(len(r["outcomes"]) for r in runs)
        lost = sum(c.lost_first_step for c in followed)
        cells = [f"{percentile([c[s] for c in chains], 0.5):.0f} / {percentile([c[s] for c in chains], 0.9):.0f}"
                 for s in STAGES] if chains else ["-"] * len(STAGES)  # fmt: skip
        per = [v for r in runs for v in r["per_episode_p50"]]
        medians[variant] = percentile([c["total"] for c in chains], 0.5) if chains else float("nan")
        print(f"| {variant} | {ok}/{total} | {len(chains)} | {lost} | " + " | ".join(cells)
              + f" | {', '.join(f'{v:.0f}' for v in per)} |")  # fmt: skip
    shipped, baseline = VARIANTS  # the first is what ships, the second its baseline
    base, new = medians[baseline], medians[shipped]
    per_episode = [v for r in results[shipped] for v in r["per_episode_p50"]]
    for variant in VARIANTS:  # the chain stage by stage, from the chunks' and states' own stamps
        chains = [ChunkChain(**c).stages_ms for r in results[variant] for c in r["chains"]]
        print(f"\n## {variant}: where the time goes ({len(chains)} chunks pooled)")
        print("| stage | p50 ms | p90 ms | p99 ms | mean ms |\n|---|---|---|---|---|")
        for stage in ordered_stages():
            values = [c[stage] for c in chains if stage in c]
            if values:
                label = f"↳ {LABELS[stage]}" if stage in DETAIL_STAGES else LABELS[stage]
                print(f"| {label} | {percentile(values, 0.5):.1f} | {percentile(values, 0.9):.1f} | "
                      f"{percentile(values, 0.99):.1f} | {statistics.fmean(values):.1f} |")  # fmt: skip
    print(f"\ntotal p50: shipped {new:.0f} ms vs baseline {base:.0f} ms (x{new / base:.2f}); target <= 40 ms: "
          f"{'met' if new <= 40 else 'MISSED'}; median of per-episode p50s: "
          f"{statistics.median(per_episode):.0f} ms")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
