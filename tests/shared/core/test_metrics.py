"""Prometheus text rendering."""

from __future__ import annotations

import threading

import pytest

from vlacell.core.metrics import Histogram, Metric, render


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


def test_a_histogram_renders_cumulative_buckets_sum_and_count() -> None:
    h = Histogram("vlacell_stage_ms", "stage latency", buckets=(1, 5, 10))
    for value in (0.5, 1.0, 3.0, 7.5, 50.0):  # 1.0 counts in le="1": the bound is inclusive
        h.observe(value, stage="inference")
    h.observe(2.0, stage="transport")
    assert h.count(stage="inference") == 5 and h.count(stage="transport") == 1 and h.count(stage="none") == 0
    assert render([h.metric()], service="policy").splitlines() == [
        "# HELP vlacell_stage_ms stage latency",
        "# TYPE vlacell_stage_ms histogram",
        'vlacell_stage_ms_bucket{service="policy",stage="inference",le="1"} 2',
        'vlacell_stage_ms_bucket{service="policy",stage="inference",le="5"} 3',
        'vlacell_stage_ms_bucket{service="policy",stage="inference",le="10"} 4',
        'vlacell_stage_ms_bucket{service="policy",stage="inference",le="+Inf"} 5',
        'vlacell_stage_ms_sum{service="policy",stage="inference"} 62',
        'vlacell_stage_ms_count{service="policy",stage="inference"} 5',
        'vlacell_stage_ms_bucket{service="policy",stage="transport",le="1"} 0',
        'vlacell_stage_ms_bucket{service="policy",stage="transport",le="5"} 1',
        'vlacell_stage_ms_bucket{service="policy",stage="transport",le="10"} 1',
        'vlacell_stage_ms_bucket{service="policy",stage="transport",le="+Inf"} 1',
        'vlacell_stage_ms_sum{service="policy",stage="transport"} 2',
        'vlacell_stage_ms_count{service="policy",stage="transport"} 1',
    ]


def test_a_histogram_refuses_non_finite_values_and_unordered_buckets() -> None:
    h = Histogram("x_ms", "x", buckets=(1, 2))
    with pytest.raises(ValueError, match="finite"):
        h.observe(float("nan"))
    assert h.count() == 0 and h.metric().samples == []
    with pytest.raises(ValueError, match="increasing"):
        Histogram("y_ms", "y", buckets=(2, 1))


def test_observations_from_many_threads_are_all_counted() -> None:
    h = Histogram("x_ms", "x")

    def work() -> None:
        for _ in range(2000):
            h.observe(1.0)

    threads = [threading.Thread(target=work) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert h.count() == 8000
