"""Frame-set assembly: freshness rules (table-driven), skew and stall detection on a manual clock, and one real
run with capture workers at three different rates."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np
import pytest

from vlacell.camera.capture import CaptureWorker
from vlacell.camera.config import CameraConfig
from vlacell.camera.sources.base import FrameSource, RawFrame, SourceContext, SourceError, make_source
from vlacell.camera.sync import ProcessedFrame, assemble, frame_age_ns, stale_reason
from vlacell.core.clock import ManualClock

MS = 1_000_000
EPOCH = 1_700_000_000_000_000_000
PIXELS = np.zeros((2, 2, 3), np.uint8)


def frame(
    camera: str, capture_ms: float, received_ms: float | None = None, sequence: int = 0
) -> ProcessedFrame:
    """A processed frame captured at ``capture_ms`` of wall time past EPOCH, arrived at ``received_ms`` of
    monotonic time (default: at capture)."""
    received = capture_ms if received_ms is None else received_ms
    return ProcessedFrame(
        camera=camera,
        pixels=PIXELS,
        jpeg=None,
        capture_ns=EPOCH + round(capture_ms * MS),
        received_monotonic_ns=round(received * MS),
        sequence=sequence,
        source_sequence=sequence,
        processing_ns=0,
        input_size_px=(2, 2),
    )


@dataclass(frozen=True)
class Case:
    id: str
    latest: dict[str, ProcessedFrame | None]
    required: set[str]
    now_ms: float
    expect_frames: list[str]
    expect_missing: dict[str, str]
    expect_optional: dict[str, str]
    expect_skew_ms: float = 0.0
    failed: dict[str, str] | None = None


BOUND_MS = 200
CASES = [
    Case("all fresh", {"a": frame("a", 990), "b": frame("b", 960), "c": frame("c", 999)}, {"a", "b", "c"},
         1000, ["a", "b", "c"], {}, {}, expect_skew_ms=39),
    Case("required stale is left out with its age", {"a": frame("a", 588), "b": frame("b", 990)}, {"a", "b"},
         1000, ["b"], {"a": "stale: last frame 412 ms old"}, {}),
    Case("age exactly at the bound is still fresh", {"a": frame("a", 800)}, {"a"}, 1000, ["a"], {}, {}),
    Case("one ms past the bound is stale", {"a": frame("a", 799)}, {"a"}, 1000, [],
         {"a": "stale: last frame 201 ms old"}, {}),
    Case("no frame yet", {"a": None, "b": frame("b", 999)}, {"a", "b"}, 1000, ["b"], {"a": "no frame yet"}, {}),
    Case("failed camera is left out even with a young frame", {"a": frame("a", 999)}, {"a"}, 1000, [],
         {"a": "failed: crop outside"}, {}, failed={"a": "crop outside"}),
    Case("optional stale camera does not make the set incomplete", {"a": frame("a", 990), "w": frame("w", 500)},
         {"a"}, 1000, ["a"], {}, {"w": "stale: last frame 500 ms old"}),
    Case("optional camera without frames", {"a": frame("a", 990), "w": None}, {"a"}, 1000, ["a"], {},
         {"w": "no frame yet"}),
    Case("no cameras required, none fresh", {"w": None}, set(), 1000, [], {}, {"w": "no frame yet"}),
    Case("device clock ahead: arrival age still catches a stall", {"a": frame("a", 1500, received_ms=700)},
         {"a"}, 1000, [], {"a": "stale: last frame 300 ms old"}, {}),
    Case("old capture stamp of a just-arrived frame is stale", {"a": frame("a", 600, received_ms=999)},
         {"a"}, 1000, [], {"a": "stale: last frame 400 ms old"}, {}),
]  # fmt: skip


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_assemble_rules(case: Case) -> None:
    stale = dict.fromkeys(case.latest, BOUND_MS * MS)
    out = assemble(
        case.latest,
        case.required,
        stale,
        EPOCH + round(case.now_ms * MS),
        now_monotonic_ns=round(case.now_ms * MS),
        failed=case.failed,
    )
    assert [f.camera for f in out.frames] == case.expect_frames
    assert out.missing == case.expect_missing
    assert out.optional_missing == case.expect_optional
    assert out.complete == (not case.expect_missing)
    assert out.skew_ns == round(case.expect_skew_ms * MS)


def test_assemble_rejects_inconsistent_arguments() -> None:
    with pytest.raises(ValueError, match="required cameras"):
        assemble({"a": None}, {"b"}, {"a": 1}, 0)
    with pytest.raises(ValueError, match="no staleness bound"):
        assemble({"a": None}, {"a"}, {}, 0)


def test_age_and_reason_helpers() -> None:
    f = frame("a", 100, received_ms=150)
    assert frame_age_ns(f, EPOCH + 300 * MS) == 200 * MS
    assert frame_age_ns(f, EPOCH + 300 * MS, 400 * MS) == 250 * MS
    assert frame_age_ns(f, EPOCH, 0) == 0  # never negative
    assert stale_reason(412_400_000) == "stale: last frame 412 ms old"


def test_three_rates_on_a_manual_clock_skew_bounded_and_stall_flagged_within_the_bound() -> None:
    """30, 15 and 60 fps cameras (with their own processing latency) sampled by a 30 Hz output for 3 s; the
    15 fps camera stalls at t = 2 s. Skew stays within the slowest period; the stall is flagged as soon as the
    last frame is older than the bound, and no set ever carries a frame older than its bound."""
    clock = ManualClock(start_ns=0, epoch_ns=EPOCH)
    periods_ms = {"fast": 1000 / 60, "mid": 1000 / 30, "slow": 1000 / 15}
    latency_ms = {"fast": 2.0, "mid": 5.0, "slow": 8.0}
    offset_ms = {"fast": 3.0, "mid": 11.0, "slow": 29.0}  # cameras are not in phase
    bound_ns = dict.fromkeys(periods_ms, BOUND_MS * MS)
    stall_at_ms = 2000.0
    latest: dict[str, ProcessedFrame | None] = dict.fromkeys(periods_ms)
    next_capture = dict(offset_ms)
    pending: list[tuple[float, ProcessedFrame]] = []  # (ready at ms, frame)
    next_tick_ms = 1000 / 30
    worst_skew_ns = 0
    flagged_at_ms: float | None = None
    for step in range(3000 * 4):  # 0.25 ms steps
        t_ms = step / 4
        clock.advance(0 if step == 0 else MS // 4)
        for name, due in next_capture.items():
            if t_ms >= due and not (name == "slow" and t_ms >= stall_at_ms):
                captured = frame(name, due, received_ms=due)
                pending.append((due + latency_ms[name], captured))
                next_capture[name] = due + periods_ms[name]
        for ready, f in [p for p in pending if p[0] <= t_ms]:
            pending.remove((ready, f))
            latest[f.camera] = f
        if t_ms < next_tick_ms:
            continue
        next_tick_ms += 1000 / 30
        out = assemble(
            latest, set(periods_ms), bound_ns, clock.now_ns(), now_monotonic_ns=clock.monotonic_ns()
        )
        for f in out.frames:
            assert clock.now_ns() - f.capture_ns <= BOUND_MS * MS, "a frame older than its bound was reused"
        if len(out.frames) == 3 and t_ms < stall_at_ms:
            worst_skew_ns = max(worst_skew_ns, out.skew_ns)
        if t_ms > 300 and t_ms < stall_at_ms:
            assert out.complete, f"at {t_ms} ms: {out.missing}"
        if t_ms >= stall_at_ms and "slow" in out.missing and flagged_at_ms is None:
            flagged_at_ms = t_ms
            assert out.missing["slow"].startswith("stale: last frame ")
            assert not out.complete and [f.camera for f in out.frames] == ["fast", "mid"]
    slowest_period_ns = periods_ms["slow"] * MS
    assert 0 < worst_skew_ns <= slowest_period_ns + max(latency_ms.values()) * MS
    assert flagged_at_ms is not None
    last_slow_capture = next_capture["slow"] - periods_ms["slow"]
    # flagged by the first output tick after the last frame got older than the bound
    assert last_slow_capture + BOUND_MS < flagged_at_ms <= last_slow_capture + BOUND_MS + 1000 / 30 + 0.25


class Stallable(FrameSource):
    """A real synthetic source that can be frozen: while ``stalled`` is set, reads block (like a hung camera)
    and time out with :class:`SourceError`."""

    def __init__(self, inner: FrameSource) -> None:
        self.inner = inner
        self.stalled = threading.Event()

    def open(self) -> None:
        self.inner.open()

    def read(self, timeout_s: float) -> RawFrame:
        if self.stalled.is_set():
            time.sleep(timeout_s)
            raise SourceError("stalled")
        return self.inner.read(timeout_s)

    def close(self) -> None:
        self.inner.close()

    @property
    def nominal_size(self) -> tuple[int, int] | None:
        return self.inner.nominal_size


def synthetic_camera(name: str, fps: float, size: tuple[int, int] = (320, 240)) -> CameraConfig:
    return CameraConfig.model_validate(
        {"name": name, "source": {"type": "synthetic", "width_px": size[0], "height_px": size[1], "fps": fps}}
    )


@pytest.mark.slow
@pytest.mark.timeout(30)
def test_real_workers_three_rates_skew_within_one_period_and_stall_flagged() -> None:
    """Three capture threads (60, 30 and 15 fps) sampled at 30 Hz for 2 s on the system clock, then the
    15 fps camera hangs: skew within its period (+ scheduling slack), and the stall is flagged within the
    bound (+ one output period)."""
    cameras = [synthetic_camera("fast", 60), synthetic_camera("mid", 30), synthetic_camera("slow", 15)]
    sources = {c.name: Stallable(make_source(c.source, SourceContext())) for c in cameras}
    workers = {c.name: CaptureWorker(c, source=sources[c.name], read_timeout_s=1.0) for c in cameras}
    bound_ns = {c.name: c.stale_after_ns for c in cameras}
    for w in workers.values():
        w.start()
    try:
        skews: list[int] = []
        start = time.monotonic()
        while time.monotonic() - start < 5:
            if all(w.latest() is not None for w in workers.values()):
                break
            time.sleep(0.01)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2.0:
            out = assemble({n: w.latest() for n, w in workers.items()}, set(workers), bound_ns, time.time_ns(),
                           now_monotonic_ns=time.monotonic_ns())  # fmt: skip
            assert out.complete, out.missing
            skews.append(out.skew_ns)
            time.sleep(1 / 30)
        slack_ns = 40 * MS  # thread scheduling and processing on a loaded CI machine
        assert max(skews) <= 1e9 / 15 + slack_ns, f"skew p100 {max(skews) / MS:.1f} ms"
        sources["slow"].stalled.set()
        stalled_at = time.monotonic()
        while True:
            out = assemble({n: w.latest() for n, w in workers.items()}, set(workers), bound_ns, time.time_ns(),
                           now_monotonic_ns=time.monotonic_ns())  # fmt: skip
            if "slow" in out.missing:
                break
            assert time.monotonic() - stalled_at < 1.0, "stall not flagged"
            time.sleep(1 / 30)
        age_ms = out.ages_ns["slow"] / MS  # at the tick that flagged it
        assert out.missing["slow"].startswith("stale: last frame ")
        assert BOUND_MS <= age_ms <= BOUND_MS + 1000 / 30 + 50, age_ms
        assert {f.camera for f in out.frames} == {"fast", "mid"}
    finally:
        for w in workers.values():
            w.request_stop()
        for w in workers.values():
            assert w.join(2.0)
