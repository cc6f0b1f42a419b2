"""Benchmark: complexity columns, weight size, timing split, Markdown/CSV, CLI errors."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

import fruitnet
from fruitnet.benchmark.report import to_markdown
from fruitnet.benchmark.speed import benchmark_models
from fruitnet.benchmark.timing import sample_frame, time_side_by_side
from fruitnet.models.complexity import weight_size_mb

ROOT = Path(__file__).resolve().parents[2]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


TINY = """nc: 1
backbone:
  - [-1, 1, Conv, [8, 3, 2]]
  - [-1, 1, Conv, [16, 3, 2]]
  - [-1, 1, Conv, [16, 3, 2]]
  - [-1, 1, Conv, [32, 3, 2]]
  - [-1, 1, Conv, [32, 3, 2]]
head:
  - [[2, 3, 4], 1, Detect, [nc]]
"""


def test_weight_size_is_the_fp16_state_dict():
    model = fruitnet.build_model("yolov8n.yaml", nc=80)
    size = weight_size_mb(model)
    assert 2 * 3_157_200 / 1e6 < size < 2 * 3_157_200 / 1e6 + 0.2  # params + key/pickle overhead


@pytest.mark.export
def test_two_models_side_by_side_in_both_runtimes(tmp_path, load_tool):
    tiny = tmp_path / "tiny.yaml"
    tiny.write_text(TINY)
    rows = benchmark_models(
        ["yolov8n.yaml", str(tiny)], imgsz=128, runs=3, warmup=1, nc=1, threads=1,
        image=sample_frame((180, 320)),
    )  # fmt: skip
    assert [(r.model, r.runtime) for r in rows] == [
        ("yolov8n.yaml", "torch"), ("yolov8n.yaml", "onnx"),
        ("tiny.yaml", "torch"), ("tiny.yaml", "onnx"),
    ]  # fmt: skip
    assert rows[0].params == 3_011_043
    assert rows[2].params == fruitnet.profile(fruitnet.build_model(tiny), 128)["params"]
    for r in rows:
        assert r.pre_ms > 0 and r.infer_ms > 0 and r.post_ms > 0 and r.threads >= 1
        assert r.infer_p90_ms >= r.infer_ms and r.total_ms >= r.infer_ms and r.fps > 0
    assert abs(rows[0].gflops - 8.19 / 25) < 0.02  # thop convention, (128 / 640)² of 8.19
    table = to_markdown(rows)
    assert table.startswith("| Model | Runtime | Params | GFLOPs | Weights (MB)")
    assert "3,011,043" in table and "letterbox" in table and "thop" in table
    tool = load_tool("benchmark")
    out_csv, out_md = tmp_path / "b.csv", tmp_path / "b.md"
    args = [str(tiny), "--imgsz", "64", "--runs", "2", "--warmup", "0", "--threads", "1"]
    assert tool.main([*args, "--runtime", "onnx", "--csv", str(out_csv), "--md", str(out_md)]) == 0
    with out_csv.open() as fh:
        (row,) = list(csv.DictReader(fh))
    assert row["runtime"] == "onnx" and int(row["params"]) == rows[2].params
    assert out_md.read_text().startswith("| Model |")


def test_cli_rejects_bad_input(capsys, load_tool):
    tool = load_tool("benchmark")
    assert tool.main(["yolov8n.yaml", "--runtime", "tensorrt"]) == 2
    assert tool.main(["missing.pt", "--runtime", "torch", "--runs", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("error:") for line in err)


def test_side_by_side_timing_alternates_blocks_and_reverses_order():
    calls: list[str] = []
    fns = {name: (lambda name=name: calls.append(name)) for name in "abc"}
    samples = time_side_by_side(fns, runs=25, warmup=2, block=10)
    assert {k: len(v) for k, v in samples.items()} == {"a": 25, "b": 25, "c": 25}
    assert calls[:6] == list("aabbcc")  # warm-up
    rounds = calls[6:]
    # round 0: a, b, c; round 1: c, b, a; round 2: a, b, c — each block one untimed call + runs
    sizes = [11, 11, 11, 11, 11, 11, 6, 6, 6]
    order = list("abccbaabc")
    expected = [name for name, n in zip(order, sizes) for _ in range(n)]
    assert rounds == expected
    assert all(np.all(v >= 0) for v in samples.values())


def test_duplicate_model_names_are_rejected():
    with pytest.raises(ValueError, match="duplicate model names"):
        benchmark_models(["yolov8n.yaml", "yolov8n.yaml"], runtimes=("torch",), runs=1)


def test_torch_precision_and_memory_format_rows(tmp_path):
    """The torch variants run through the predictor's own options (the timed call is
    ``Predictor.run_model``): channels-last input, bf16 autocast with an fp32 decode."""
    from fruitnet.benchmark import speed

    tiny = tmp_path / "tiny.yaml"
    tiny.write_text(TINY)
    runtimes = ("torch", "torch-cl", "torch-bf16", "torch-bf16-cl")
    rows = benchmark_models([str(tiny)], imgsz=64, runs=2, warmup=0, threads=1,
                            runtimes=runtimes, image=sample_frame((90, 160)))  # fmt: skip
    assert [r.runtime for r in rows] == list(runtimes)
    assert all(r.infer_ms > 0 for r in rows)
    model = fruitnet.build_model(tiny)
    ctx = speed.BuildContext(imgsz=64, batch=1, threads=1, conf=0.25, iou=0.7, tmp=tmp_path)
    built = {}
    for name in runtimes:
        runner = speed.RUNTIME_BUILDERS[name]("tiny", model, ctx)
        built[name] = (runner.precision.name, runner.channels_last)
    assert built == {"torch": ("fp32", False), "torch-cl": ("fp32", True),
                     "torch-bf16": ("bf16", False), "torch-bf16-cl": ("bf16", True)}  # fmt: skip
