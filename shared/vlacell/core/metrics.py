"""Prometheus text exposition (format 0.0.4) without a client library: counters and gauges from snapshots,
histograms from :class:`Histogram` (cumulative buckets, ``_sum``, ``_count``)."""

from __future__ import annotations

import bisect
import math
import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Literal

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"

#: bucket bounds (ms) for the latency chain's stages: from a fraction of a control tick to a slow model's seconds
LATENCY_BUCKETS_MS: tuple[float, ...] = (0.5, 1, 2, 4, 8, 16, 33, 50, 100, 200, 500, 1000, 2000, 5000)


@dataclass
class Metric:
    """One metric family: name, type, help line and its labelled samples (a histogram's carry the suffix of
    their sample name: ``_bucket``, ``_sum``, ``_count``)."""

    name: str
    kind: Literal["counter", "gauge", "histogram"]
    help: str
    samples: list[tuple[dict[str, str], float]] = field(default_factory=list)
    suffixes: list[str] = field(default_factory=list)  # per sample, "" for counters and gauges

    def add(self, value: float, _suffix: str = "", **labels: str) -> None:
        """Append a sample with ``labels`` (``_suffix``: a histogram's sample name suffix)."""
        self.samples.append((labels, value))
        self.suffixes.append(_suffix)


class Histogram:
    """A cumulative histogram per label set, for observations in one unit (the name says which).

    Thread-safe: :meth:`observe` from any thread (a control thread, the event loop), :meth:`metric` snapshots
    under the same lock. Non-finite observations raise ``ValueError`` (they would poison ``_sum``)."""

    def __init__(self, name: str, help: str, buckets: Sequence[float] = LATENCY_BUCKETS_MS) -> None:
        if not buckets or list(buckets) != sorted(set(buckets)):
            raise ValueError(f"histogram buckets must be increasing and distinct, not {list(buckets)}")
        self.name, self.help, self.buckets = name, help, tuple(float(b) for b in buckets)
        self._lock = threading.Lock()
        # labels (sorted items) -> counts per bucket (the last: above every bound), sum, count
        self._series: dict[tuple[tuple[str, str], ...], tuple[list[int], list[float]]] = {}

    def observe(self, value: float, **labels: str) -> None:
        """Count one observation of ``value`` under ``labels``."""
        if not math.isfinite(value):
            raise ValueError(f"{self.name}: a histogram observes finite values, not {value}")
        key = tuple(sorted(labels.items()))
        index = bisect.bisect_left(self.buckets, value)  # the first bound >= value ("le" is inclusive)
        with self._lock:
            counts, total = self._series.setdefault(key, ([0] * (len(self.buckets) + 1), [0.0]))
            counts[index] += 1
            total[0] += value

    def count(self, **labels: str) -> int:
        """Observations so far under ``labels``."""
        with self._lock:
            series = self._series.get(tuple(sorted(labels.items())))
            return sum(series[0]) if series is not None else 0

    def metric(self) -> Metric:
        """The family as exposition samples: ``_bucket{le=...}`` (cumulative, ``+Inf`` last), ``_sum``,
        ``_count`` per label set."""
        out = Metric(self.name, "histogram", self.help)
        with self._lock:
            series = [
                (dict(key), list(counts), total[0]) for key, (counts, total) in sorted(self._series.items())
            ]
        for labels, counts, total in series:
            running = 0
            for bound, n in zip((*self.buckets, math.inf), counts, strict=True):
                running += n
                out.add(running, "_bucket", **labels, le="+Inf" if math.isinf(bound) else _number(bound))
            out.add(total, "_sum", **labels)
            out.add(running, "_count", **labels)
        return out


def _escape_help(value: str) -> str:
    return value.replace("\\", "\\\\").replace("\n", "\\n")


def _escape(value: str) -> str:
    """Label values escape backslash, newline and double quote; help text only the first two."""
    return _escape_help(value).replace('"', '\\"')


def _number(value: float) -> str:
    if math.isnan(value):
        return "NaN"
    if math.isinf(value):
        return "+Inf" if value > 0 else "-Inf"
    return repr(int(value)) if float(value).is_integer() and abs(value) < 2**53 else repr(float(value))


def render(metrics: Iterable[Metric], **common: str) -> str:
    """The exposition text of ``metrics``; ``common`` labels (service, cell) are added to every sample."""
    lines: list[str] = []
    for metric in metrics:
        lines.append(f"# HELP {metric.name} {_escape_help(metric.help)}")
        lines.append(f"# TYPE {metric.name} {metric.kind}")
        suffixes = metric.suffixes or [""] * len(metric.samples)
        for (labels, value), suffix in zip(metric.samples, suffixes, strict=True):
            merged = {**common, **labels}
            text = ",".join(f'{k}="{_escape(v)}"' for k, v in merged.items())
            name = metric.name + suffix
            lines.append(f"{name}{{{text}}} {_number(value)}" if text else f"{name} {_number(value)}")
    return "\n".join(lines) + "\n"
