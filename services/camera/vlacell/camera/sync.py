"""Synchronisation: the newest processed frame of every camera, assembled into one frame set per output tick.

Pure logic (no threads, no I/O, no clock of its own): :func:`assemble` takes each camera's latest
:class:`ProcessedFrame` (or None), the required cameras, each camera's staleness bound and the time of the
tick, and returns an :class:`Assembly`: the frames to publish, the cameras left out with the reason, whether
the set is complete, and the capture-time skew between the frames it holds.

Rules:

- Every camera contributes its newest frame. A frame younger than its camera's staleness bound may appear in
  several consecutive sets (a 15 fps camera in a 30 Hz output); one older than the bound is never silently
  reused: it is left out, and the reason names its age (``"stale: last frame 412 ms old"``). A camera without
  any frame yet is ``"no frame yet"``; a camera whose worker gave up is ``"failed: <error>"`` (even if its
  last frame is still young: a failed camera delivers nothing more).
- ``complete`` is False exactly when a *required* camera is left out. Such cameras are :attr:`Assembly.missing`
  (what travels in ``FrameSet.missing``). A non-required camera that is left out is listed in
  :attr:`Assembly.optional_missing` and does not make the set incomplete; it is not put into
  ``FrameSet.missing`` because the message contract (``vlacell.contracts.messages.camera``) makes a set
  complete exactly when ``missing`` is empty. Its reason is on ``GET /cameras``, ``/readyz`` and in ``/metrics``.
- Age: ``now_ns - capture_ns`` (the device's capture stamp, wall clock), and, when ``now_monotonic_ns`` is
  given, at least the time since the frame arrived on this host (``now_monotonic_ns -
  received_monotonic_ns``). The second term keeps a stalled device stale even when its clock runs ahead of
  this host's; the first catches a device that delivers old frames. With synchronised clocks (NTP / PTP, or
  one host) the age is the true capture age.
- Skew: the spread of capture times (newest minus oldest) among the frames in the set. Since each camera
  contributes its newest frame, the skew is bounded by the slowest camera's frame period plus the difference
  in processing latency.
"""

from __future__ import annotations

from collections.abc import Mapping, Set
from dataclasses import dataclass, field
from typing import Any

import numpy as np

Image = np.ndarray[Any, np.dtype[np.uint8]]


@dataclass(frozen=True)
class ProcessedFrame:
    """One camera frame after its pipeline (and JPEG encoding, where configured).

    - ``pixels``: RGB uint8 (H, W, 3), C-contiguous; shared between readers: treat as read-only.
    - ``jpeg``: the JPEG bitstream of ``pixels`` when the camera's encoding is ``jpeg``, else None.
    - ``capture_ns``: capture time, ns since the Unix epoch (the device's stamp).
    - ``received_monotonic_ns``: when the source delivered the frame, this host's monotonic clock (ns).
    - ``sequence``: the capture worker's count of processed frames (0 first); ``source_sequence``: the
      source's own frame number.
    - ``processing_ns``: from the source delivering the frame to the processed frame being stored (pipeline
      plus encoding), ns.
    - ``input_size_px``: (width, height) of the raw frame.
    """

    camera: str
    pixels: Image
    jpeg: bytes | None
    capture_ns: int
    received_monotonic_ns: int
    sequence: int
    source_sequence: int
    processing_ns: int
    input_size_px: tuple[int, int]

    @property
    def size_px(self) -> tuple[int, int]:
        """(width, height) of the processed image."""
        return int(self.pixels.shape[1]), int(self.pixels.shape[0])


@dataclass(frozen=True)
class Assembly:
    """What one output tick publishes (see the module docstring for the rules).

    - ``frames``: the fresh frames, in the order of the cameras given to :func:`assemble`.
    - ``missing``: required cameras left out -> reason (``FrameSet.missing``).
    - ``optional_missing``: non-required cameras left out -> reason (informational).
    - ``complete``: no required camera is missing.
    - ``skew_ns``: newest minus oldest capture time among ``frames`` (0 with fewer than two frames).
    - ``ages_ns``: age of every camera's latest frame, fresh or not (cameras without a frame are absent).
    """

    frames: tuple[ProcessedFrame, ...]
    missing: dict[str, str]
    optional_missing: dict[str, str]
    complete: bool
    skew_ns: int
    ages_ns: dict[str, int] = field(default_factory=dict)

    @property
    def all_missing(self) -> dict[str, str]:
        """Every camera left out, required or not, with the reason."""
        return {**self.missing, **self.optional_missing}


def frame_age_ns(frame: ProcessedFrame, now_ns: int, now_monotonic_ns: int | None = None) -> int:
    """Age of ``frame`` at wall time ``now_ns`` (and monotonic time ``now_monotonic_ns``, if given), ns, >= 0.

    See the module docstring: the larger of the capture age and the time since arrival.
    """
    age = now_ns - frame.capture_ns
    if now_monotonic_ns is not None:
        age = max(age, now_monotonic_ns - frame.received_monotonic_ns)
    return max(age, 0)


def stale_reason(age_ns: int) -> str:
    """The reason text of a stale frame: ``"stale: last frame 412 ms old"``."""
    return f"stale: last frame {age_ns / 1e6:.0f} ms old"


def assemble(
    latest: Mapping[str, ProcessedFrame | None],
    required: Set[str],
    stale_after_ns: Mapping[str, int],
    now_ns: int,
    *,
    now_monotonic_ns: int | None = None,
    failed: Mapping[str, str] | None = None,
) -> Assembly:
    """Assemble one frame set at wall time ``now_ns`` (ns since the epoch).

    ``latest``: every configured camera -> its newest processed frame (None before the first);
    ``required``: the cameras whose absence makes the set incomplete; ``stale_after_ns``: each camera's
    staleness bound (ns); ``failed``: cameras whose capture worker gave up -> the error.

    Raises ``ValueError`` when ``required`` names a camera not in ``latest``, or a camera of ``latest`` has no
    staleness bound.
    """
    unknown = set(required) - set(latest)
    if unknown:
        raise ValueError(f"required cameras {sorted(unknown)} are not among the cameras {sorted(latest)}")
    unbounded = set(latest) - set(stale_after_ns)
    if unbounded:
        raise ValueError(f"cameras {sorted(unbounded)} have no staleness bound")
    failed = failed or {}
    frames: list[ProcessedFrame] = []
    missing: dict[str, str] = {}
    optional: dict[str, str] = {}
    ages: dict[str, int] = {}
    for name, frame in latest.items():
        reason: str | None = None
        if frame is not None:
            ages[name] = frame_age_ns(frame, now_ns, now_monotonic_ns)
        if name in failed:
            reason = f"failed: {failed[name]}"
        elif frame is None:
            reason = "no frame yet"
        elif ages[name] > stale_after_ns[name]:
            reason = stale_reason(ages[name])
        if reason is None:
            assert frame is not None
            frames.append(frame)
        elif name in required:
            missing[name] = reason
        else:
            optional[name] = reason
    stamps = [f.capture_ns for f in frames]
    skew = max(stamps) - min(stamps) if len(stamps) > 1 else 0
    return Assembly(tuple(frames), missing, optional, not missing, skew, ages)
