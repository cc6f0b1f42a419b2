"""Ultralytics' own model YAMLs build unchanged, with Ultralytics' parameter counts.

The YAML text is read from an installed ``ultralytics`` package (located without importing it);
the test is skipped when the package is absent.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

import fruitnet

SPEC = importlib.util.find_spec("ultralytics")
CFG = Path(SPEC.origin).parent / "cfg" / "models" if SPEC and SPEC.origin else None

CASES = [
    ("v8/yolov8.yaml", "n", 80, 3157200, 8.86),
    ("11/yolo11.yaml", "n", 80, 2624080, 6.67),
    ("12/yolo12.yaml", "n", 80, 2602288, 7.63),
    ("v5/yolov5.yaml", "n", 80, 2654816, 7.84),
    ("v8/yolov8.yaml", "s", 1, 11135987, 28.64),
]


@pytest.mark.skipif(CFG is None, reason="ultralytics is not installed")
@pytest.mark.parametrize(("rel", "scale", "nc", "params", "gflops"), CASES)
def test_ultralytics_yaml_builds_unchanged(rel, scale, nc, params, gflops, tmp_path):
    source = CFG / rel
    # Users name the scale in the file name: yolov8n.yaml -> yolov8.yaml at scale n.
    named = tmp_path / f"{source.stem}{scale}.yaml"
    named.write_text(source.read_text())
    model = fruitnet.build_model(named, nc=nc)
    assert model.scale == scale
    stats = fruitnet.profile(model, imgsz=640)
    assert stats["params"] == params
    assert stats["gflops"] == pytest.approx(gflops, rel=0.02)
