"""``vlacell mcap latency FILE``: where the time goes from camera capture to the first motor command, per chunk,
reconstructed from what the recording already holds.

For every action chunk on ``policy.actions`` (its ``observation_stamp_ns`` is the oldest capture of the frame set
it was computed from):

- **capture -> frame set**: the frame set whose oldest capture is that stamp, published by the camera service at
  its ``header.stamp_ns`` (the camera service's output tick, and the frames' own age when it took them);
- **frame set -> chunk**: the chunk's ``header.stamp_ns`` minus the frame set's (transport to the policy, the wait
  for the robot's chunk request, the inference);
- **chunk -> first applied**: the first ``robot.state`` whose ``applied_observation_stamp_ns`` is the chunk's,
  minus the chunk's stamp (transport to the robot, the merge, the wait until a step is due: step ``k`` of a chunk
  is due ``k`` step periods after the capture, so a chunk that arrives after its first step's time loses it);
- **total**: capture -> first applied.

All stamps are on the cell's clock (the twin's simulated time, or the wall clock of a real cell), as each service
stamped them; the control tick (8 ms at 125 Hz) is the resolution of the last stage. Chunks with no frame set or
no applied state in the recording are counted and left out. Pure functions over typed messages; the command
prints a table (p50, p90, p99, mean per stage; ``--json`` for tools) and draws a timeline with ``--png``
(matplotlib: the ``eval`` extra). Exit status: 0, 1 when no chunk could be followed, 2 for an unreadable file.
"""

from __future__ import annotations

import json
import statistics
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from vlacell.contracts.messages import ActionChunk, ControlMode, FrameSet, Message, RobotState

#: the stages in chain order (names in the table and the JSON); every recording has them
STAGES: tuple[str, ...] = ("capture_to_frameset", "frameset_to_chunk", "chunk_to_applied", "total")
#: the finer split of the middle two, from the chunk's ``timing`` and the state's ``applied_chunk_received_ns``
#: (recordings made since those stamps exist): stage -> the coarse stage it splits
DETAIL_STAGES: dict[str, str] = {
    "frameset_to_observation": "frameset_to_chunk",
    "observation_to_inference": "frameset_to_chunk",
    "inference": "frameset_to_chunk",
    "inference_to_chunk": "frameset_to_chunk",
    "chunk_to_received": "chunk_to_applied",
    "received_to_applied": "chunk_to_applied",
}
LABELS = {
    "capture_to_frameset": "capture -> frame set published",
    "frameset_to_chunk": "frame set -> chunk published",
    "chunk_to_applied": "chunk published -> first step applied",
    "total": "capture -> first step applied",
    "frameset_to_observation": "frame set -> observation taken (transport, request, fresh-frame wait)",
    "observation_to_inference": "observation -> inference start",
    "inference": "inference",
    "inference_to_chunk": "inference end -> chunk published",
    "chunk_to_received": "chunk published -> received by the robot",
    "received_to_applied": "received -> first step applied (step due, control tick)",
}


def ordered_stages() -> list[str]:
    """Every stage in table order: each coarse stage followed by its detail stages."""
    out: list[str] = []
    for stage in STAGES:
        out.append(stage)
        out += [d for d, parent in DETAIL_STAGES.items() if parent == stage]
    return out


@dataclass(frozen=True)
class ChunkChain:
    """One chunk's chain, ms from its capture stamp (and its own times, ns on the cell's clock; the policy's and
    the robot's stamps None where the recording lacks them)."""

    capture_ns: int
    frameset_ns: int
    chunk_ns: int
    applied_ns: int
    first_due_ms: float
    step_ms: float
    request_ns: int | None = None
    observation_ns: int | None = None
    inference_start_ns: int | None = None
    inference_end_ns: int | None = None
    received_ns: int | None = None

    @property
    def stages_ms(self) -> dict[str, float]:
        """Every stage this chunk's stamps give (the coarse ones always)."""
        out = {
            "capture_to_frameset": (self.frameset_ns - self.capture_ns) / 1e6,
            "frameset_to_chunk": (self.chunk_ns - self.frameset_ns) / 1e6,
            "chunk_to_applied": (self.applied_ns - self.chunk_ns) / 1e6,
            "total": (self.applied_ns - self.capture_ns) / 1e6,
        }
        obs, start, end = self.observation_ns, self.inference_start_ns, self.inference_end_ns
        if obs is not None and start is not None and end is not None:
            out |= {
                "frameset_to_observation": (obs - self.frameset_ns) / 1e6,
                "observation_to_inference": (start - obs) / 1e6,
                "inference": (end - start) / 1e6,
                "inference_to_chunk": (self.chunk_ns - end) / 1e6,
            }
        if self.received_ns is not None:
            out |= {
                "chunk_to_received": (self.received_ns - self.chunk_ns) / 1e6,
                "received_to_applied": (self.applied_ns - self.received_ns) / 1e6,
            }
        return out

    @property
    def lost_first_step(self) -> bool:
        """Whether the first applied step was not the chunk's first (it arrived after that step's time)."""
        return (self.applied_ns - self.capture_ns) / 1e6 >= self.first_due_ms + self.step_ms - 1e-6


@dataclass(frozen=True)
class LatencyReport:
    chains: list[ChunkChain]
    chunks: int
    no_frameset: int
    never_applied: int

    def stats(self) -> dict[str, dict[str, float]]:
        """Per stage: p50, p90, p99, mean (ms)."""
        out: dict[str, dict[str, float]] = {}
        for stage in ordered_stages():
            values = [c.stages_ms[stage] for c in self.chains if stage in c.stages_ms]
            if values:
                out[stage] = {"p50": percentile(values, 0.5), "p90": percentile(values, 0.9),
                              "p99": percentile(values, 0.99), "mean": statistics.fmean(values)}  # fmt: skip
        return out

    def to_json(self) -> dict[str, Any]:
        return {"chunks": self.chunks, "followed": len(self.chains), "no_frameset": self.no_frameset,
                "never_applied": self.never_applied, "lost_first_step": sum(c.lost_first_step for c in self.chains),
                "stages_ms": self.stats(), "chains": [asdict(c) for c in self.chains]}  # fmt: skip


def percentile(values: Sequence[float], q: float) -> float:
    """The ``q`` quantile by the nearest rank (what the benchmarks report)."""
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


def chains(messages: Iterable[Message]) -> LatencyReport:
    """Follow every chunk in ``messages`` (the recording's frame sets, chunks and robot states, in any order)."""
    frameset_at: dict[int, int] = {}  # oldest capture -> the first frame set's stamp
    chunks: list[ActionChunk] = []
    applied_at: dict[int, tuple[int, int | None]] = {}  # observation stamp -> the first state applying it:
    # its stamp and when the robot received the chunk
    for message in messages:
        if isinstance(message, FrameSet) and message.frames:
            oldest = min(f.header.stamp_ns for f in message.frames)
            frameset_at.setdefault(oldest, message.header.stamp_ns)
        elif isinstance(message, ActionChunk):
            chunks.append(message)
        elif isinstance(message, RobotState) and message.mode is ControlMode.CHUNK:
            obs = message.applied_observation_stamp_ns
            if obs is not None:
                previous = applied_at.get(obs)
                if previous is None or message.header.stamp_ns < previous[0]:
                    applied_at[obs] = (message.header.stamp_ns, message.applied_chunk_received_ns)
    followed: list[ChunkChain] = []
    no_frameset = never_applied = 0
    for chunk in chunks:
        obs = chunk.observation_stamp_ns
        if obs not in frameset_at:
            no_frameset += 1
            continue
        if obs not in applied_at:
            never_applied += 1
            continue
        targets = chunk.target_stamps_ns
        step_ms = float(targets[1] - targets[0]) / 1e6 if len(targets) > 1 else 0.0
        applied_ns, received_ns = applied_at[obs]
        timing = chunk.timing
        followed.append(ChunkChain(
            obs, frameset_at[obs], chunk.header.stamp_ns, applied_ns, float(targets[0] - obs) / 1e6, step_ms,
            request_ns=timing.request_ns if timing else None,
            observation_ns=timing.observation_ns if timing else None,
            inference_start_ns=timing.inference_start_ns if timing else None,
            inference_end_ns=timing.inference_end_ns if timing else None,
            received_ns=received_ns,
        ))  # fmt: skip
    return LatencyReport(followed, len(chunks), no_frameset, never_applied)


def table(report: LatencyReport) -> list[str]:
    """The report as text lines (a Markdown table and a summary)."""
    stats = report.stats()
    lines = [f"{report.chunks} chunks, {len(report.chains)} followed from capture to the first applied step "
             f"({report.no_frameset} without their frame set in the recording, {report.never_applied} never "
             f"applied)", "", "| stage | p50 ms | p90 ms | p99 ms | mean ms |", "|---|---|---|---|---|"]  # fmt: skip
    for stage in ordered_stages():
        if stage in stats:
            s = stats[stage]
            label = f"↳ {LABELS[stage]}" if stage in DETAIL_STAGES else LABELS[stage]
            lines.append(f"| {label} | {s['p50']:.1f} | {s['p90']:.1f} | {s['p99']:.1f} | {s['mean']:.1f} |")
    if report.chains:
        first = report.chains[0]
        lost = sum(c.lost_first_step for c in report.chains)
        lines += ["", f"a chunk's first step is due {first.first_due_ms:.1f} ms after its capture (steps every "
                  f"{first.step_ms:.1f} ms); {lost} of {len(report.chains)} chunks lost their first step "
                  "(they reached the robot after its time)"]  # fmt: skip
    return lines


def timeline_png(report: LatencyReport, path: Path) -> None:
    """Each chunk's chain as a stacked bar over the episode's time. Raises ``ImportError`` without matplotlib."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = min(c.capture_ns for c in report.chains)
    fig, ax = plt.subplots(figsize=(10, 5.5))
    x = [(c.capture_ns - t0) / 1e9 for c in report.chains]
    bottom = [0.0] * len(report.chains)
    detailed = all(set(DETAIL_STAGES) <= c.stages_ms.keys() for c in report.chains)
    stages = ["capture_to_frameset", *DETAIL_STAGES] if detailed else list(STAGES[:3])
    palette = ("#4e79a7", "#f28e2b", "#e15759", "#76b7b2", "#59a14f", "#edc948", "#b07aa1")
    for stage, colour in zip(stages, palette, strict=False):
        heights = [c.stages_ms[stage] for c in report.chains]
        ax.bar(x, heights, bottom=bottom, width=0.12, color=colour, label=LABELS[stage])
        bottom = [b + h for b, h in zip(bottom, heights, strict=True)]
    ax.set_ylim(0, max(bottom) * 1.05)  # the tallest bar whole
    due = report.chains[0].first_due_ms
    ax.axhline(due, color="grey", linestyle="--", linewidth=1, label=f"first step due ({due:.0f} ms)")
    ax.set_xlabel("episode time of the capture (s)")
    ax.set_ylabel("ms after capture")
    ax.set_title("capture -> first motor command, per chunk")
    ax.legend(
        loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2, fontsize=8, frameon=False
    )  # off the bars
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def report_json(report: LatencyReport) -> str:
    return json.dumps(report.to_json(), indent=2)
