"""Benchmark of a mask model: mask assembly timed as its own column, box models unchanged."""

from __future__ import annotations

import pytest

from fruitnet.benchmark.report import to_markdown
from fruitnet.benchmark.timing import sample_frame

pytestmark = [pytest.mark.export, pytest.mark.usefixtures("one_torch_thread")]


def test_mask_assembly_has_its_own_column():
    from fruitnet.benchmark.speed import benchmark_models

    rows = benchmark_models(
        ["yolov8n-seg.yaml", "yolov8n.yaml"], imgsz=64, runs=2, warmup=0, nc=1, threads=1,
        conf=0.001, image=sample_frame((90, 160)),
    )  # fmt: skip
    seg, box = rows[:2], rows[2:]
    for r in seg:
        assert r.mask_count == 1 and r.masks > 0 and r.mask_ms > 0
        parts = r.pre_ms + r.infer_ms + r.post_ms + r.mask_ms
        assert abs(r.total_ms - parts) < 0.05  # rounding of the parts only
    for r in box:
        assert (r.mask_count, r.mask_ms, r.masks) == (0, 0.0, 0.0)
    table = to_markdown(rows)
    header = table.splitlines()[0]
    assert "| NMS (ms) | Masks (ms) | Instances | Total (ms) |" in header
    assert "Masks = assembly" in table
    assert "Masks (ms)" not in to_markdown(box)
