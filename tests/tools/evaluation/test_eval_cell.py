"""``vlacell eval`` end to end: real cells (every service a process) on the twin, in lockstep on the cell's clock.

The scripted expert passes the smoke suite (one trial of each test), random actions fail a part of it (so the
scoring can fail), an interrupted run resumes, neither the score nor the trajectory depends on the machine's load
(exact lockstep), and the twin at
the reference's camera sizes (well below real time) still gets the cube into the box. Besides the smoke suite,
a few trials each (the paper suite is a benchmark, not a test).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from tests.harness.paths import REPO
from vlacell.core.lifecycle import normal_scheduling
from vlacell.mcap.reader import open_episode

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def run_eval(out: Path, *args: str, timeout_s: float = 240) -> subprocess.CompletedProcess[str]:
    argv = [sys.executable, "-m", "vlacell.tools.cli", "eval", "--out", str(out), *args]
    return subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=timeout_s, check=False)


def rows(out: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()]


def no_cell_processes_of(out: Path) -> bool:
    """No process of this run's cells is alive (their command lines name the cell, which names the run's pid)."""
    cells = {r["cell"] for r in rows(out)} if (out / "trials.jsonl").exists() else set()
    found = subprocess.run(["ps", "-ww", "-eo", "args"], capture_output=True, text=True, check=True).stdout
    return not any(f"--cell {cell} " in found for cell in cells)


#: the whole smoke suite: one trial of each test T1-T9
SCRIPTED = ("--suite", "smoke")
#: what the load test repeats under load
LOADED = ("--suite", "smoke", "--only", "T1,T6")


@pytest.fixture(scope="module")
def scripted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The scripted expert over the smoke suite on an idle machine (shared by the tests below)."""
    out = tmp_path_factory.mktemp("scripted") / "eval"
    done = run_eval(out, *SCRIPTED)
    assert done.returncode == 0, done.stdout + done.stderr[-4000:]
    return out


@pytest.mark.timeout(300)
def test_the_scripted_expert_passes_the_smoke_suite(scripted: Path) -> None:
    out = scripted
    result = rows(out)
    assert len(result) == 9 and all(r["error"] is None for r in result), result
    placed = sum(r["placed"] for r in result)
    assert placed / len(result) >= 0.9, [(r["key"], r["picked"], r["placed"]) for r in result]
    report = json.loads((out / "report.json").read_text())
    assert report["aggregates"]["all"]["n"] == 7 and {t["id"] for t in report["tests"]} == {
        f"T{i}" for i in range(1, 10)
    }
    assert (out / "chart.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and "## T6" in (
        out / "report.md"
    ).read_text()
    taken = next(r for r in result if r["test"] == "T6")["taken"]
    assert taken in ("green", "gray"), "T6 records which cube was taken"
    picked = [r for r in result if r["picked"]]
    assert picked and all(r["approach_m"] <= 0.01 and r["closed_at_m"] <= 0.01 for r in picked), [
        (r["key"], r["approach_m"], r["closed_at_m"]) for r in result
    ]  # the expert closes the gripper on the cube's centre: how near, measured from robot.state and sim.scene
    for r in result:  # every trial recorded, every recording readable, with the trial's scene in it
        episode = open_episode(Path(r["mcap"]))
        assert episode.scan.sound
        assert episode.metadata["vlacell.episode"]["task"] == r["prompt"]
        assert any(key.endswith("/sim/task") for key in episode.topics())
    assert no_cell_processes_of(out)


@pytest.mark.timeout(300)
def test_random_actions_fail_and_an_interrupted_run_resumes(tmp_path: Path) -> None:
    out = tmp_path / "eval"
    subset = ("--suite", "smoke", "--only", "T1,T2,T3,T4", "--policy", "random")
    argv = [
        sys.executable,
        "-m",
        "vlacell.tools.cli",
        "eval",
        "--out",
        str(out),
        *subset,
        "--time-limit-s",
        "5",
    ]
    proc = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    results = out / "trials.jsonl"
    deadline = time.monotonic() + 180
    while not (results.exists() and len(results.read_text().splitlines()) >= 1):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err[-3000:]
    kept = rows(out)
    assert 1 <= len(kept) < 4 and no_cell_processes_of(out)
    refused = run_eval(out, *subset, timeout_s=120)
    assert refused.returncode == 2 and "--resume" in refused.stderr, "an existing result is never overwritten"
    resumed = run_eval(out, *subset, "--time-limit-s", "5", "--resume", timeout_s=240)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    final = rows(out)
    assert len(final) == 4 and {r["key"] for r in kept} <= {r["key"] for r in final}
    assert len({r["key"] for r in final}) == 4, "no trial ran twice"
    commands = json.loads((out / "eval.json").read_text())["commands"]
    assert len(commands) == 2 and commands[1].endswith("--resume"), commands
    assert "one after the other into this directory" in (out / "report.md").read_text()
    assert sum(r["placed"] for r in final) == 0, [(r["key"], r["placed"]) for r in final]
    approach = sorted(r["approach_m"] for r in final)
    # random actions do not home in on the cube (the expert comes within 1 cm)
    assert approach[len(approach) // 2] > 0.02, approach


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a live process (``/proc/<pid>/stat``)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def burn() -> list[subprocess.Popen[bytes]]:
    """Keep every core busy: four spinning processes per core at normal priority (the cell runs dozens of
    threads: with fewer, the scheduler still gives it most of the machine)."""
    count = 4 * (os.cpu_count() or 2)
    normal_scheduling()  # they inherit this thread's policy: real-time burners would starve the machine outright
    spin = "import os; os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))\nwhile True: pass"
    return [subprocess.Popen([sys.executable, "-c", spin]) for _ in range(count)]


@pytest.mark.timeout(400)
def test_the_score_does_not_depend_on_the_machines_load(tmp_path: Path, scripted: Path) -> None:
    burners = burn()
    started = time.monotonic()
    try:
        loaded = run_eval(tmp_path / "loaded", *LOADED, timeout_s=360)
        busy_s = [cpu_seconds(b.pid) for b in burners]
    finally:
        for b in burners:
            b.kill()
            b.wait()
    assert loaded.returncode == 0, loaded.stderr[-3000:]
    elapsed = time.monotonic() - started
    # the load was real: runnable on every core the whole time, the burners took well over half a core's worth
    # of the machine from the cell (0.75 cores of 2 here; the cell's threads won the rest)
    assert sum(busy_s) > 0.6 * elapsed, f"the burners ran {busy_s} CPU s in {elapsed:.0f} s"

    def outcome(out: Path) -> list[tuple[Any, ...]]:
        """Each trial's outcome and how it got there: in exact lockstep (the default) the same trajectory, so
        the same duration to the tick and the same closest approach to 0.1 mm (as rows keep it)."""
        return [(r["key"], r["picked"], r["placed"], r["taken"], r["duration_s"], r["approach_m"],
                 r["closed_at_m"]) for r in rows(out) if r["test"] in ("T1", "T6")]  # fmt: skip

    idle = outcome(scripted)
    assert len(idle) == 2 and outcome(tmp_path / "loaded") == idle
    assert all(row[2] for row in idle), "a positive control: they succeed"


@pytest.mark.timeout(300)
def test_an_episode_at_the_reference_camera_size_still_succeeds(tmp_path: Path) -> None:
    out = tmp_path / "eval"
    done = run_eval(out, "--suite", "smoke", "--only", "T1", "--camera-size", "720x720", timeout_s=280)
    assert done.returncode == 0, done.stderr[-3000:]
    (row,) = rows(out)
    assert row["picked"] and row["placed"], row
    factor = row["duration_s"] / row["wall_s"]
    sys.stderr.write(f"720x720: {factor:.2f} cell seconds per host second\n")
