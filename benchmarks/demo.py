"""``vlacell demo`` wall time per episode, with the reference's synchronous chunking as the baseline.

Runs ``vlacell demo --episodes N --no-export`` as a subprocess (exactly README command (a)'s job without the
dataset export, which is timed separately once) twice per round: as shipped (asynchronous chunks, the robot's
``chunk_request_threshold`` 0.5) and with ``VLACELL_ROBOT_CHUNK_REQUEST_THRESHOLD=0`` (the robot asks only when
its queue ran dry: observe -> infer -> execute). Reads each run's ``summary.json``: per-episode duration (start
to stop over HTTP), pick and place times, the whole wall time (cell start to stop); medians over all episodes.

Run from the repository root::

    .venv/bin/python benchmarks/demo.py                  # 2 rounds x 3 episodes per mode, then one export
    .venv/bin/python benchmarks/demo.py --rounds 1 --episodes 2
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

MODES = {"async (shipped)": {}, "sync (reference stall)": {"VLACELL_ROBOT_CHUNK_REQUEST_THRESHOLD": "0"}}


def run_demo(out: Path, episodes: int, seed: int, env_extra: dict[str, str], export: bool) -> dict[str, Any]:
    argv = [sys.executable, "-m", "vlacell.tools.cli", "demo", "--episodes", str(episodes), "--seed", str(seed),
            "--out", str(out), "--log-level", "WARNING"] + ([] if export else ["--no-export"])  # fmt: skip
    started = time.monotonic()
    proc = subprocess.run(argv, env={**os.environ, **env_extra}, capture_output=True, text=True, check=False)
    wall = time.monotonic() - started
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}
    return {"code": proc.returncode, "wall_s": wall, "summary": summary, "tail": proc.stdout[-2000:]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--episodes", type=int, default=3)
    args = parser.parse_args()
    print(f"# {' '.join(shlex.quote(a) for a in sys.argv)}")
    print(f"# {platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}")
    durations: dict[str, list[float]] = {m: [] for m in MODES}
    walls: dict[str, list[float]] = {m: [] for m in MODES}
    success: dict[str, list[bool]] = {m: [] for m in MODES}
    with tempfile.TemporaryDirectory(prefix="vlacell-demo-bench-") as tmp:
        for r in range(args.rounds):
            for mode, env in MODES.items():  # interleaved: machine drift hits both alike
                out = Path(tmp) / f"{r}-{len(env)}"
                result = run_demo(out, args.episodes, seed=100 * r, env_extra=env, export=False)
                episodes = result["summary"].get("episodes", [])
                durations[mode] += [e["duration_s"] for e in episodes]
                success[mode] += [e["outcome"] == "success" for e in episodes]
                walls[mode].append(result["wall_s"])
                print(f"round {r + 1} {mode}: exit {result['code']}, {result['wall_s']:.1f} s, "
                      f"episodes {[round(e['duration_s'], 1) for e in episodes]}", file=sys.stderr)  # fmt: skip
        exported = run_demo(Path(tmp) / "export", 1, seed=7, env_extra={}, export=True)
    print(
        f"\n{args.rounds} rounds x {args.episodes} episodes per mode (scenario seeds shared by both modes)\n"
    )
    print("| mode | success | episode s p50 | min | max | demo wall s p50 (cell up + episodes + stop) |")
    print("|---|---|---|---|---|---|")
    for mode in MODES:
        d = durations[mode]
        print(f"| {mode} | {sum(success[mode])}/{len(success[mode])} | {statistics.median(d):.1f} | {min(d):.1f} | "
              f"{max(d):.1f} | {statistics.median(walls[mode]):.1f} |")  # fmt: skip
    ratio = statistics.median(durations["sync (reference stall)"]) / statistics.median(
        durations["async (shipped)"]
    )
    print(f"\nsync / async episode time: x{ratio:.2f}")
    print(
        f"one full demo of 1 episode with the dataset export: {exported['wall_s']:.1f} s (exit {exported['code']})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
