"""Prometheus text rendering."""

from __future__ import annotations

from vlacell.core.metrics import Metric, render


def test_render_families_with_common_labels_and_escaping() -> None:
    m = Metric("vlacell_x_total", "counter", 'things "counted"\nhere')
    m.add(3, topic='a"b')
    g = Metric("vlacell_age_seconds", "gauge", "age")
    g.add(0.25)
    g.add(float("nan"), topic="none")
    text = render([m, g], service="robot")
    assert text.splitlines() == [
        '# HELP vlacell_x_total things "counted"\\nhere',
        "# TYPE vlacell_x_total counter",
        'vlacell_x_total{service="robot",topic="a\\"b"} 3',
        "# HELP vlacell_age_seconds age",
        "# TYPE vlacell_age_seconds gauge",
        'vlacell_age_seconds{service="robot"} 0.25',
        'vlacell_age_seconds{service="robot",topic="none"} NaN',
    ]


def test_render_without_labels() -> None:
    m = Metric("up", "gauge", "1 if up")
    m.add(1)
    assert render([m]).splitlines()[-1] == "up 1"
