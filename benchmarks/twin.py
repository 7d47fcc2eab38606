"""Speed of the MuJoCo twin: physics alone, the full control loop with cameras, and frame render times.

Run from the repository root::

    .venv/bin/python benchmarks/twin.py              # defaults: 3 runs x 5 s of simulated time per setting
    .venv/bin/python benchmarks/twin.py --quick      # 1 run x 1 s, smoke test

What is measured (median over ``--runs``; each run resets the default scenario first):

1. physics only: ``mujoco.mj_step`` back to back on the default scene (arm holding its start pose, one cube
   on the table), in steps per second of wall time.
2. the control loop without cameras: ``TwinSim.step`` at 125 Hz (4 physics steps of 2 ms each, damped-least-
   squares IK, finger ramp), the arm following a slow circular twist (0.05 m/s) so the servos work; reported
   as the real-time factor = simulated seconds per wall second.
3. the same plus all three cameras (top, side, wrist) rendered every 1/30 s of simulated time, at each
   ``--sizes`` (default 256x256 and 640x480): real-time factor.
4. render time per frame: ``TwinSim.render`` of each camera timed alone during run 3 (update_scene + render +
   read-back into a numpy array), median in ms, per camera and size.
"""

from __future__ import annotations

import argparse
import os
import platform
import shlex
import statistics
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np

from vlacell.contracts.scenario import Scenario
from vlacell.robot.twin.model import CAMERAS, TwinModelConfig
from vlacell.robot.twin.sim import TwinConfig, TwinSim


def physics_steps_per_s(sim: TwinSim, steps: int) -> float:
    sim.reset(Scenario.default())
    start = time.perf_counter()
    mujoco.mj_step(sim.model, sim.data, nstep=steps)
    return steps / (time.perf_counter() - start)


def control_run(sim: TwinSim, sim_s: float, fps: float | None, render_ms: dict[str, list[float]]) -> float:
    """One run of ``sim_s`` simulated seconds; returns the real-time factor."""
    sim.reset(Scenario.default())
    period = sim.config.control_period_s
    next_frame = 0.0
    start = time.perf_counter()
    for i in range(round(sim_s / period)):
        t = i * period
        twist = 0.05 * np.array([np.cos(t), np.sin(t), 0.0])
        sim.step(twist, np.zeros(3), 0.025 if (t % 4.0) < 2.0 else 0.0)
        if fps is not None and sim.time_s + 1e-9 >= next_frame:
            next_frame += 1.0 / fps
            for camera in CAMERAS:
                t0 = time.perf_counter()
                sim.render(camera)
                render_ms[camera].append((time.perf_counter() - t0) * 1e3)
    return sim.time_s / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--runs", type=int, default=3, help="runs per setting (the median is reported)")
    parser.add_argument("--sim-s", type=float, default=5.0, help="simulated seconds per control run")
    parser.add_argument(
        "--physics-steps", type=int, default=20_000, help="physics steps per physics-only run"
    )
    parser.add_argument("--fps", type=float, default=30.0, help="camera rate in simulated time")
    parser.add_argument("--sizes", nargs="+", default=["256x256", "640x480"], help="frame sizes WIDTHxHEIGHT")
    parser.add_argument("--quick", action="store_true", help="1 run of 1 s (smoke test)")
    args = parser.parse_args()
    if args.quick:
        args.runs, args.sim_s, args.physics_steps = 1, 1.0, 2_000

    rows: list[tuple[str, str]] = []
    base = TwinSim(TwinConfig())
    physics = [physics_steps_per_s(base, args.physics_steps) for _ in range(args.runs)]
    rows.append(("physics only (mj_step, 2 ms)", f"{statistics.median(physics):,.0f} steps/s"))
    rtf = [control_run(base, args.sim_s, None, {}) for _ in range(args.runs)]
    rows.append(("control 125 Hz + physics 500 Hz, no cameras", f"{statistics.median(rtf):.1f}x real time"))
    base.close()

    render_rows: list[tuple[str, str]] = []
    for size in args.sizes:
        width, height = (int(v) for v in size.lower().split("x"))
        cfg = TwinModelConfig(camera_sizes=dict.fromkeys(CAMERAS, (width, height)))
        sim = TwinSim(TwinConfig(model=cfg))
        sim.reset(Scenario.default())
        for camera in CAMERAS:  # create the GL context outside the timed runs
            sim.render(camera)
        render_ms: dict[str, list[float]] = {c: [] for c in CAMERAS}
        rtf = [control_run(sim, args.sim_s, args.fps, render_ms) for _ in range(args.runs)]
        label = f"control + physics + 3 cameras at {args.fps:g} Hz, {width}x{height}"
        rows.append((label, f"{statistics.median(rtf):.2f}x real time"))
        for camera in CAMERAS:
            render_rows.append(
                (f"{camera} {width}x{height}", f"{statistics.median(render_ms[camera]):.2f} ms")
            )
        sim.close()

    print(f"command: {shlex.join([sys.executable, *sys.argv])}")
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, mujoco {mujoco.__version__},"
        f" MUJOCO_GL={os.environ['MUJOCO_GL']}, runs={args.runs}, sim_s={args.sim_s}\n"
    )
    print("| what | median |\n|---|---|")
    for what, value in rows:
        print(f"| {what} | {value} |")
    print("\n| render, per frame | median |\n|---|---|")
    for what, value in render_rows:
        print(f"| {what} | {value} |")


if __name__ == "__main__":
    main()
