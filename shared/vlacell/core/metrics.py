"""Prometheus text exposition (format 0.0.4) without a client library: counters and gauges from snapshots."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Literal

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"


@dataclass
class Metric:
    """One metric family: name, type, help line and its labelled samples."""

    name: str
    kind: Literal["counter", "gauge"]
    help: str
    samples: list[tuple[dict[str, str], float]] = field(default_factory=list)

    def add(self, value: float, **labels: str) -> None:
        """Append a sample with ``labels``."""
        self.samples.append((labels, value))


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
        for labels, value in metric.samples:
            merged = {**common, **labels}
            text = ",".join(f'{k}="{_escape(v)}"' for k, v in merged.items())
            lines.append(
                f"{metric.name}{{{text}}} {_number(value)}" if text else f"{metric.name} {_number(value)}"
            )
    return "\n".join(lines) + "\n"
